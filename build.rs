//! With the cargo feature `embree` (default on): finds an installed Embree (4 or 3), generates
//! FFI bindings from *its* headers with bindgen and links it. Sets `cfg(embree)` (and
//! `cfg(embree4)` for Embree 4) when it succeeds; when Embree is missing it warns and the crate
//! builds with the pure-Rust BVH only. Without the feature (`--no-default-features`) it does
//! nothing: a BVH-only build that needs neither Embree nor libclang.
//!
//! Environment (read with the feature on):
//! - `EMBREE_DIR`: an install prefix (`$EMBREE_DIR/include/embree4|embree3/rtcore.h`, the
//!   library in `$EMBREE_DIR/lib` or `$EMBREE_DIR/lib/<multiarch>`). Set explicitly, it must
//!   hold Embree: a wrong prefix fails the build instead of silently falling back.
//! - `OBSCURANCE_REQUIRE_EMBREE=1`: a missing Embree, or a bindgen / libclang failure, fails
//!   the build (CI sets it so a broken install can never ship a BVH-only binary).
//! - `OBSCURANCE_NO_EMBREE=1`: build without Embree even if it is installed (to check the
//!   BVH-only build; it wins over `EMBREE_DIR`, and conflicts with `OBSCURANCE_REQUIRE_EMBREE`).
//! - `BINDGEN_EXTRA_CLANG_ARGS`: read by bindgen itself (extra include paths for libclang).
//!
//! The bindings always come from the headers of the very library we link, never from a
//! vendored copy. Embree's ray/hit structs change size between minor releases: the
//! `embree4-sys` crate vendors the 4.2 headers, whose `RTCRayHit` has no `instPrimID`, and an
//! Embree 4.4 library writes past the end of that struct (we measured it). Struct layouts are
//! an ABI of the installed library, so only its own headers can describe them.

use std::env;
use std::path::{Path, PathBuf};

const INSTALL_HINT: &str = "install Embree and libclang (Debian/Ubuntu: `apt-get install libembree-dev \
libclang-dev`; Debian 13 ships Embree 4 under the same package name), or set EMBREE_DIR to an \
Embree install prefix";

/// An Embree install: where its headers are, which major version, where to link from.
struct Install {
    /// `.../include/embree3` or `.../include/embree4`.
    header_dir: PathBuf,
    major: u32,
    /// Extra directory to search for the library (`None` for the system's default paths).
    lib_dir: Option<PathBuf>,
}

fn main() {
    println!("cargo::rustc-check-cfg=cfg(embree)");
    println!("cargo::rustc-check-cfg=cfg(embree4)");
    println!("cargo::rerun-if-changed=build.rs");
    viewer_bundle();
    for var in [
        "EMBREE_DIR",
        "OBSCURANCE_REQUIRE_EMBREE",
        "OBSCURANCE_NO_EMBREE",
        "BINDGEN_EXTRA_CLANG_ARGS",
    ] {
        println!("cargo::rerun-if-env-changed={var}");
    }

    let require = flag("OBSCURANCE_REQUIRE_EMBREE");
    if env::var_os("CARGO_FEATURE_EMBREE").is_none() {
        if require {
            fail(
                "OBSCURANCE_REQUIRE_EMBREE=1 but the `embree` feature is off (--no-default-features); \
                 enable it or unset OBSCURANCE_REQUIRE_EMBREE",
            );
        }
        return;
    }
    if flag("OBSCURANCE_NO_EMBREE") {
        if require {
            fail(
                "OBSCURANCE_NO_EMBREE=1 and OBSCURANCE_REQUIRE_EMBREE=1 contradict each other; unset one",
            );
        }
        println!(
            "cargo::warning=OBSCURANCE_NO_EMBREE=1: building without the Embree backend (bvh only)"
        );
        return;
    }

    let install = match find_install() {
        Ok(Some(i)) => i,
        Ok(None) => {
            // Watch the system include directory so installing Embree later re-runs this
            // script (a new directory there changes the scan's newest mtime).
            println!("cargo::rerun-if-changed=/usr/include");
            let msg = format!(
                "no Embree found (looked for /usr/include/embree4 and /usr/include/embree3); {INSTALL_HINT}"
            );
            if require {
                fail(&format!("OBSCURANCE_REQUIRE_EMBREE=1 but {msg}"));
            }
            println!("cargo::warning=building without the Embree backend (bvh only): {msg}");
            return;
        }
        Err(msg) => fail(&msg),
    };

    // Regenerate when the installed Embree changes (upgrade, 3 → 4): its config header
    // carries the version. (Not the whole prefix: EMBREE_DIR=/usr would scan all of /usr.)
    let config = install.header_dir.join("rtcore_config.h");
    println!("cargo::rerun-if-changed={}", config.display());

    let out = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let bindings = out.join("embree_bindings.rs");
    if let Err(e) = generate(&install, &bindings) {
        let msg = format!(
            "found Embree {} headers in {} but bindgen could not generate bindings: {e}; \
             install libclang (`apt-get install libembree-dev libclang-dev`) or pass include paths in \
             BINDGEN_EXTRA_CLANG_ARGS",
            install.major,
            install.header_dir.display()
        );
        if require {
            fail(&format!("OBSCURANCE_REQUIRE_EMBREE=1 but {msg}"));
        }
        println!("cargo::warning=building without the Embree backend (bvh only): {msg}");
        return;
    }

    if let Some(dir) = &install.lib_dir {
        println!("cargo::rustc-link-search=native={}", dir.display());
        // A private prefix is not on the loader's path: record it in the binaries.
        println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display());
    }
    println!("cargo::rustc-link-lib=dylib=embree{}", install.major);
    println!("cargo::rustc-cfg=embree");
    if install.major == 4 {
        println!("cargo::rustc-cfg=embree4");
    }
}

/// Embed the viewer's script (our `assets/viewer/viewer.js` bundled with three.js by
/// `scripts/setup`) when it is there: `OBSCURANCE_VIEWER_JS`, else `target/viewer/viewer.bundle.js`.
/// Sets `cfg(viewer_js)`; without it `obscurance view` looks for the file at run time.
fn viewer_bundle() {
    println!("cargo::rustc-check-cfg=cfg(viewer_js)");
    println!("cargo::rerun-if-env-changed=OBSCURANCE_VIEWER_JS");
    let manifest =
        PathBuf::from(env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let path = env::var_os("OBSCURANCE_VIEWER_JS")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest.join("target/viewer/viewer.bundle.js"));
    if !path.is_file() {
        return;
    }
    println!("cargo::rerun-if-changed={}", path.display());
    let out = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    if std::fs::copy(&path, out.join("viewer.js")).is_ok() {
        println!("cargo::rustc-cfg=viewer_js");
    }
}

/// Whether an environment flag is set to something other than empty / `0`.
fn flag(name: &str) -> bool {
    env::var(name).is_ok_and(|v| !v.is_empty() && v != "0")
}

fn fail(msg: &str) -> ! {
    println!("cargo::error={msg}");
    std::process::exit(1);
}

/// `Ok(None)`: nothing installed in the default places. `Err`: an explicit `EMBREE_DIR` that
/// holds no usable Embree.
fn find_install() -> Result<Option<Install>, String> {
    if let Some(prefix) = env::var_os("EMBREE_DIR").filter(|p| !p.is_empty()) {
        let prefix = PathBuf::from(prefix);
        let Some((header_dir, major)) = headers_in(&prefix.join("include")) else {
            return Err(format!(
                "EMBREE_DIR={} has no include/embree4/rtcore.h or include/embree3/rtcore.h; \
                 point it at an Embree install prefix, unset it to use the system's Embree, \
                 or set OBSCURANCE_NO_EMBREE=1 to build without Embree",
                prefix.display()
            ));
        };
        let lib = lib_name(major);
        let candidates = [
            prefix.join("lib"),
            prefix.join("lib").join(multiarch()),
            prefix.join("lib64"),
        ];
        let Some(lib_dir) = candidates.iter().find(|d| d.join(&lib).exists()) else {
            return Err(format!(
                "EMBREE_DIR={} has Embree {major} headers but no {lib} in lib/, lib/{} or lib64/",
                prefix.display(),
                multiarch()
            ));
        };
        return Ok(Some(Install {
            header_dir,
            major,
            lib_dir: Some(lib_dir.clone()),
        }));
    }
    let Some((header_dir, major)) = headers_in(Path::new("/usr/include")) else {
        return Ok(None);
    };
    // The development symlink must exist beside the headers, or the link step would fail
    // with a far less helpful message.
    let lib = lib_name(major);
    let system_dirs = [
        PathBuf::from("/usr/lib").join(multiarch()),
        PathBuf::from("/usr/lib"),
        PathBuf::from("/usr/lib64"),
    ];
    if !system_dirs.iter().any(|d| d.join(&lib).exists()) {
        return Err(format!(
            "found Embree {major} headers in {} but no {lib} in /usr/lib/{}, /usr/lib or /usr/lib64; {INSTALL_HINT}",
            header_dir.display(),
            multiarch()
        ));
    }
    Ok(Some(Install {
        header_dir,
        major,
        lib_dir: None,
    }))
}

/// Embree 4 first: when both are installed, the newer API wins.
fn headers_in(include: &Path) -> Option<(PathBuf, u32)> {
    [(4, "embree4"), (3, "embree3")]
        .into_iter()
        .find_map(|(major, dir)| {
            let d = include.join(dir);
            d.join("rtcore.h").is_file().then_some((d, major))
        })
}

fn lib_name(major: u32) -> String {
    format!("libembree{major}.so")
}

/// Debian's multiarch directory name for the target, e.g. `x86_64-linux-gnu`.
fn multiarch() -> String {
    let arch = env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_else(|_| "x86_64".into());
    format!("{arch}-linux-gnu")
}

/// Without the feature there is no bindgen (an optional build-dependency).
#[cfg(not(feature = "embree"))]
fn generate(_install: &Install, _out: &Path) -> Result<(), String> {
    // Never called: `main` returns before looking for Embree without the feature.
    Err("the `embree` feature is off".into())
}

/// Run bindgen over the install's `rtcore.h`. bindgen panics when libclang cannot be loaded;
/// that is caught and reported like any other failure.
#[cfg(feature = "embree")]
fn generate(install: &Install, out: &Path) -> Result<(), String> {
    let header = install.header_dir.join("rtcore.h");
    // The major version must agree with the directory it came from, or the cfg would lie.
    let config = std::fs::read_to_string(install.header_dir.join("rtcore_config.h"))
        .map_err(|e| format!("cannot read rtcore_config.h: {e}"))?;
    let major_define = format!("#define RTC_VERSION_MAJOR {}", install.major);
    if !config.lines().any(|l| l.trim() == major_define) {
        return Err(format!(
            "{} does not say `{major_define}`",
            install.header_dir.join("rtcore_config.h").display()
        ));
    }
    let include = install
        .header_dir
        .parent()
        .map(|p| p.to_path_buf())
        .unwrap_or_else(|| install.header_dir.clone());
    let header_s = header.to_string_lossy().into_owned();
    let include_arg = format!("-I{}", include.display());
    let result = std::panic::catch_unwind(move || {
        bindgen::Builder::default()
            .header(header_s)
            .clang_arg(include_arg)
            .allowlist_function("rtc.*")
            .allowlist_type("RTC.*")
            .allowlist_var("RTC.*")
            // Enum constants keep their C names (`RTC_ERROR_NONE`), typed by the enum's alias.
            .default_enum_style(bindgen::EnumVariation::Consts)
            .prepend_enum_name(false)
            .derive_default(true)
            .derive_debug(false)
            .layout_tests(true)
            .generate_comments(false)
            .generate()
    });
    match result {
        Ok(Ok(b)) => b
            .write_to_file(out)
            .map_err(|e| format!("cannot write {}: {e}", out.display())),
        Ok(Err(e)) => Err(e.to_string()),
        Err(panic) => Err(panic
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "bindgen panicked".into())),
    }
}
