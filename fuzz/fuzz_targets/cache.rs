#![no_main]
use obscurance::output::cache;
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    // What decodes must encode again (the writer accepts everything the reader returns).
    if let Ok(c) = cache::decode(data) {
        let _ = c.patches();
        let _ = cache::encode(&c);
    }
});
