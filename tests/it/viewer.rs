//! `obscurance view`: the page is self-contained (the bake's own bytes inside, nothing loaded
//! from elsewhere), `--serve` answers on 127.0.0.1 with that page only, and in a real browser
//! (headless Chromium, software GL) the page shows the bake: not blank, AO on and off differ,
//! the lightmap view shows the atlas. The browser test skips when Chromium is absent unless
//! OBSCURANCE_REQUIRE_CHROMIUM=1 (CI sets it).

use crate::common::bin;
use base64::Engine;
use std::io::{BufRead, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Bake the Cornell box (small and quick) into `out` with extra CLI arguments.
fn bake_cornell(out: &Path, extra: &[&str]) {
    let st = Command::new(bin())
        .arg("bake")
        .arg(repo().join("scenes/cornell-box.obj"))
        .arg("-o")
        .arg(out)
        .args(["--samples", "48", "-q"])
        .args(extra)
        .status()
        .expect("run bake");
    assert!(st.success(), "bake failed");
}

/// The text between `<script id="ID" ...>` and `</script>` in the page.
fn embedded<'a>(html: &'a str, id: &str) -> &'a str {
    let open = format!("<script id=\"{id}\"");
    let start = html
        .find(&open)
        .unwrap_or_else(|| panic!("no {id} element"));
    let body = &html[start..];
    let gt = body.find('>').expect("tag end") + 1;
    let end = body.find("</script>").expect("element end");
    &body[gt..end]
}

/// A stand-in for the three.js bundle, for the tests that do not run a browser.
fn dummy_script(dir: &Path) -> PathBuf {
    let p = dir.join("dummy.js");
    std::fs::write(&p, "document.title = 'dummy </script> inside';\n").unwrap();
    p
}

#[test]
fn view_page_embeds_the_bake_itself_and_loads_nothing_from_elsewhere() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cb");
    bake_cornell(&out, &["--lightmap", "64"]);
    let js = dummy_script(dir.path());
    let (ok, err) = view(&out, &js);
    assert!(ok, "{err}");
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    let b64 = base64::engine::general_purpose::STANDARD;
    // The GLB and the lightmap preview inside are byte for byte the files of the bake.
    let glb = b64
        .decode(embedded(&html, "obscurance-glb").trim())
        .unwrap();
    assert_eq!(glb, std::fs::read(out.join("scene.glb")).unwrap());
    let lm = embedded(&html, "obscurance-lightmap").trim();
    let lm = lm
        .strip_prefix("data:image/png;base64,")
        .expect("a PNG data: URL");
    assert_eq!(
        b64.decode(lm).unwrap(),
        std::fs::read(out.join("lightmap.png")).unwrap()
    );
    // The report inside is report.json's content.
    let report: serde_json::Value =
        serde_json::from_str(embedded(&html, "obscurance-report")).unwrap();
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report, on_disk);
    // No element loads anything: no src= or href= attributes, no module scripts.
    for needle in ["src=\"", "href=\"", "type=\"module\"", "<link", "<iframe"] {
        let outside_script: String = html
            .split("<script")
            .map(|s| s.split("</script>").last().unwrap_or(""))
            .collect();
        assert!(
            !outside_script.contains(needle),
            "page markup contains {needle}"
        );
    }
    // The script is inlined with its `</script` escaped so it cannot end the element early.
    assert!(html.contains("document.title = 'dummy <\\/script> inside';"));
}

/// `view DIR --viewer-js JS`: (success, stderr).
fn view(dir: &Path, js: &Path) -> (bool, String) {
    let out = Command::new(bin())
        .arg("view")
        .arg(dir)
        .arg("--viewer-js")
        .arg(js)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn view_of_a_folder_without_a_bake_fails_naming_it_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let js = dummy_script(dir.path());
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (ok, err) = view(&empty, &js);
    assert!(!ok);
    assert!(err.contains("no scene.glb"), "{err}");
    assert!(err.contains(&empty.display().to_string()), "{err}");
    assert!(!empty.join("index.html").exists());
    // A file that is not a GLB is refused with its name.
    std::fs::write(empty.join("scene.glb"), b"not a glb at all").unwrap();
    let (ok, err) = view(&empty, &js);
    assert!(!ok);
    assert!(err.contains("scene.glb") && err.contains("GLB"), "{err}");
    assert!(!empty.join("index.html").exists());
}

/// One HTTP/1.1 request; returns (status line, body).
fn http_get(addr: &str, target: &str) -> (String, Vec<u8>) {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    write!(s, "GET {target} HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("header end");
    let head = String::from_utf8_lossy(&all[..split]).to_string();
    let status = head.lines().next().unwrap_or("").to_string();
    (status, all[split + 4..].to_vec())
}

#[test]
fn view_serve_answers_on_localhost_with_the_page_only_and_stops_after_max_requests() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cb");
    bake_cornell(&out, &["--lightmap", "32", "--no-preview"]);
    let js = dummy_script(dir.path());
    let mut child = Command::new(bin())
        .arg("view")
        .arg(&out)
        .args([
            "--serve",
            "--port",
            "0",
            "--max-requests",
            "3",
            "--viewer-js",
        ])
        .arg(&js)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut addr = None;
    let mut line = String::new();
    while err.read_line(&mut line).unwrap() > 0 {
        if let Some(rest) = line.split("serving http://").nth(1) {
            addr = Some(rest.split('/').next().unwrap().to_string());
            break;
        }
        line.clear();
    }
    let addr = addr.expect("the server prints its address");
    assert!(addr.starts_with("127.0.0.1:"), "{addr}");
    let (status, body) = http_get(&addr, "/?ao=0");
    assert!(status.contains("200"), "{status}");
    assert_eq!(body, std::fs::read(out.join("index.html")).unwrap());
    // Nothing else is served: not the bake's files, not paths outside it.
    assert!(http_get(&addr, "/scene.glb").0.contains("404"));
    assert!(http_get(&addr, "/../report.json").0.contains("404"));
    // Three requests answered: the server ends by itself.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            assert!(st.success());
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("server did not stop after --max-requests 3");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

// ---------------------------------------------------------------------------------------------
// In a real browser
// ---------------------------------------------------------------------------------------------

/// Chromium and the viewer's bundle, or `None` after printing why the test is skipped (a panic
/// under OBSCURANCE_REQUIRE_CHROMIUM=1).
fn browser() -> Option<PathBuf> {
    let chromium = std::env::var_os("OBSCURANCE_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("chromium"));
    let has_chromium = Command::new(&chromium)
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    let why = if !has_chromium {
        Some(format!(
            "{} not found (Debian: apt-get install chromium; scripts/setup does)",
            chromium.display()
        ))
    } else if obscurance::output::viewer::script(None).is_err() {
        Some(obscurance::output::viewer::HOW_TO_GET.to_string())
    } else {
        None
    };
    match why {
        None => Some(chromium),
        Some(why) if std::env::var("OBSCURANCE_REQUIRE_CHROMIUM").as_deref() == Ok("1") => {
            panic!("Chromium test required (OBSCURANCE_REQUIRE_CHROMIUM=1): {why}")
        }
        Some(why) => {
            eprintln!("skipped: browser test: {why}");
            None
        }
    }
}

/// An RGB screenshot of `page?query`, 640 × 480.
struct Shot {
    width: usize,
    px: Vec<[u8; 3]>,
}

fn screenshot(chromium: &Path, page: &Path, query: &str, dir: &Path) -> Shot {
    let name = query.replace(['=', '&'], "-");
    let png = dir.join(format!("shot-{name}.png"));
    let profile = dir.join(format!("profile-{name}"));
    let url = format!("file://{}?{query}&panel=0", page.display());
    let mut child = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-gpu-sandbox",
            "--hide-scrollbars",
            "--no-first-run",
            "--window-size=640,480",
            "--virtual-time-budget=20000",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", png.display()))
        .arg(&url)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chromium");
    let deadline = Instant::now() + Duration::from_secs(180);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish {url} in 180 s");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png).unwrap_or_else(|e| panic!("no screenshot of {url}: {e}")),
    ));
    let mut reader = dec.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    let px = buf[..info.buffer_size()]
        .chunks(ch)
        .map(|c| {
            if ch >= 3 {
                [c[0], c[1], c[2]]
            } else {
                [c[0]; 3]
            }
        })
        .collect();
    Shot {
        width: info.width as usize,
        px,
    }
}

/// The page's background colour (#14171f).
const PAGE_BG: [u8; 3] = [0x14, 0x17, 0x1f];

fn near(a: [u8; 3], b: [u8; 3], tol: i32) -> bool {
    (0..3).all(|k| (i32::from(a[k]) - i32::from(b[k])).abs() <= tol)
}

fn luma(c: [u8; 3]) -> f64 {
    (f64::from(c[0]) + f64::from(c[1]) + f64::from(c[2])) / 3.0
}

/// Fraction of pixels that are not the page background, and the spread of their luma.
fn content(s: &Shot) -> (f64, f64) {
    let fg: Vec<f64> =
        s.px.iter()
            .filter(|&&c| !near(c, PAGE_BG, 3))
            .map(|&c| luma(c))
            .collect();
    let n = fg.len().max(1) as f64;
    let mean = fg.iter().sum::<f64>() / n;
    let sd = (fg.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / n).sqrt();
    (fg.len() as f64 / s.px.len() as f64, sd)
}

/// Mean absolute luma difference between two screenshots of the same size.
fn mean_diff(a: &Shot, b: &Shot) -> f64 {
    assert_eq!(a.px.len(), b.px.len());
    a.px.iter()
        .zip(&b.px)
        .map(|(&x, &y)| (luma(x) - luma(y)).abs())
        .sum::<f64>()
        / a.px.len() as f64
}

fn assert_shows_the_bake(chromium: &Path, out: &Path, dir: &Path, what: &str) {
    let page = out.join("index.html");
    let on = screenshot(chromium, &page, "ao=1&mode=ao", dir);
    let off = screenshot(chromium, &page, "ao=0&mode=ao", dir);
    assert_eq!(on.width, 640);
    let (cover_on, sd_on) = content(&on);
    let (cover_off, _) = content(&off);
    eprintln!(
        "{what}: AO on covers {cover_on:.3} (luma sd {sd_on:.1}), AO off covers {cover_off:.3}, mean |on − off| {:.2}",
        mean_diff(&on, &off)
    );
    // Not blank: the scene fills a good part of the frame, with shading in it.
    assert!(cover_on > 0.2, "{what}: AO view nearly empty ({cover_on})");
    assert!(sd_on > 8.0, "{what}: AO view is flat (luma sd {sd_on})");
    // The same geometry either way, darker with AO: corners and contacts are obscured.
    assert!(
        (cover_on - cover_off).abs() < 0.05,
        "{what}: framing differs"
    );
    assert!(
        mean_diff(&on, &off) > 3.0,
        "{what}: AO on and off look alike"
    );
    let mean = |s: &Shot| s.px.iter().map(|&c| luma(c)).sum::<f64>() / s.px.len() as f64;
    assert!(mean(&on) < mean(&off), "{what}: AO did not darken");
}

#[test]
fn browser_shows_a_lightmap_bake_with_ao_on_and_off_and_its_atlas() {
    let Some(chromium) = browser() else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cb");
    bake_cornell(&out, &["--lightmap", "256"]);
    let st = Command::new(bin()).arg("view").arg(&out).status().unwrap();
    assert!(st.success());
    assert_shows_the_bake(&chromium, &out, dir.path(), "lightmap bake");
    // The lightmap view: the atlas's charts (light grey: w near 1 on open walls) on the
    // background of empty texels (#400040), and nothing of the 3D view.
    let lm = screenshot(
        &chromium,
        &out.join("index.html"),
        "mode=lightmap",
        dir.path(),
    );
    let empty = lm.px.iter().filter(|&&c| near(c, [64, 0, 64], 6)).count() as f64;
    let charts = lm
        .px
        .iter()
        .filter(|&&c| c[0] == c[1] && c[1] == c[2] && c[0] > 150)
        .count() as f64;
    let n = lm.px.len() as f64;
    eprintln!(
        "lightmap view: empty texels {:.3}, light charts {:.3}",
        empty / n,
        charts / n
    );
    assert!(empty / n > 0.05, "no empty atlas background shown");
    assert!(charts / n > 0.2, "no charts shown");
    // The query's camera is honoured: from the top the same bake looks different.
    let top = screenshot(
        &chromium,
        &out.join("index.html"),
        "ao=1&mode=ao&camera=top",
        dir.path(),
    );
    let default = screenshot(
        &chromium,
        &out.join("index.html"),
        "ao=1&mode=ao",
        dir.path(),
    );
    assert!(content(&top).0 > 0.2, "the top view shows the scene");
    assert!(
        mean_diff(&top, &default) > 5.0,
        "camera=top looks like the default view"
    );
}

#[test]
fn browser_shows_a_per_vertex_bake_with_ao_on_and_off() {
    let Some(chromium) = browser() else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cb");
    bake_cornell(&out, &["--per-vertex"]);
    let st = Command::new(bin()).arg("view").arg(&out).status().unwrap();
    assert!(st.success());
    assert_shows_the_bake(&chromium, &out, dir.path(), "per-vertex bake");
}

/// A wavy height field of `n × n` vertices over [-1, 1]² (2(n−1)² triangles), as OBJ text:
/// troughs between crests, so w varies.
fn wavy_obj(n: usize) -> String {
    let mut s = String::with_capacity(n * n * 40);
    for j in 0..n {
        for i in 0..n {
            let x = -1.0 + 2.0 * i as f64 / (n - 1) as f64;
            let z = -1.0 + 2.0 * j as f64 / (n - 1) as f64;
            let y = 0.15 * (9.0 * x).sin() * (7.0 * z).cos();
            s += &format!("v {x:.6} {y:.6} {z:.6}\n");
        }
    }
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let a = j * n + i + 1;
            let (b, c, d) = (a + 1, a + n, a + n + 1);
            // Counter-clockwise seen from +y (the side the camera sees).
            s += &format!("f {a} {c} {b}\nf {b} {c} {d}\n");
        }
    }
    s
}

#[test]
fn browser_loads_a_page_with_a_25_mb_glb() {
    let Some(chromium) = browser() else { return };
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("wavy.obj");
    std::fs::write(&scene, wavy_obj(670)).unwrap();
    let out = dir.path().join("wavy");
    let st = Command::new(bin())
        .arg("bake")
        .arg(&scene)
        .arg("-o")
        .arg(&out)
        .args([
            "--per-vertex",
            "--samples",
            "8",
            "--lmax",
            "0.3",
            "-q",
            "--no-preview",
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let glb = std::fs::metadata(out.join("scene.glb")).unwrap().len();
    assert!(glb > 25_000_000, "the GLB is only {glb} bytes");
    let st = Command::new(bin()).arg("view").arg(&out).status().unwrap();
    assert!(st.success());
    let page = out.join("index.html");
    let on = screenshot(
        &chromium,
        &page,
        "ao=1&mode=ao&camera=0,2.2,2.2",
        dir.path(),
    );
    let off = screenshot(
        &chromium,
        &page,
        "ao=0&mode=ao&camera=0,2.2,2.2",
        dir.path(),
    );
    let (cover, sd) = content(&on);
    eprintln!(
        "{glb} byte GLB: covers {cover:.3}, luma sd {sd:.1}, mean |on − off| {:.2}",
        mean_diff(&on, &off)
    );
    assert!(cover > 0.2 && sd > 5.0, "the big scene did not render");
    assert!(mean_diff(&on, &off) > 4.0, "AO on and off look alike");
}
