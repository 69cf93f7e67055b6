#![no_main]
use obscurance::scene::lights::Lights;
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = Lights::parse(std::path::Path::new("fuzz.toml"), text);
    }
});
