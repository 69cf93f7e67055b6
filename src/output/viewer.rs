//! The offline viewer page of a bake: `OUT_DIR/index.html`, one self-contained file that opens
//! from `file://` with no server and no network.
//!
//! The page is `assets/viewer/index.html` with everything it shows embedded: `scene.glb`
//! (base64), `report.json`, `lightmap.png` and `lightmap-lit.png` (data: URLs), and one classic
//! script, our `assets/viewer/viewer.js` bundled with three.js (npm `three`, version
//! [`THREE_VERSION`]) by `scripts/setup`. Classic script and embedded data because Chromium
//! refuses ES modules and `fetch` from `file://`. [`serve`] offers the same page on 127.0.0.1 for
//! browsers that refuse even that.
//!
//! Where the script comes from ([`script`]): a file named by the caller, else
//! `$OBSCURANCE_VIEWER_JS`, else the bundle embedded at build time (build.rs copies
//! `target/viewer/viewer.bundle.js` when `scripts/setup` has made it), else that file in the
//! source tree this binary was built from.
//!
//! May use: `error`, `output::write_atomic`.

use crate::error::{Error, Result};
use base64::Engine;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// The three.js release `scripts/setup` installs and bundles (npm `three`).
pub const THREE_VERSION: &str = "0.187.0";

/// The page template (ours), with `{{NAME}}` slots [`page`] fills.
const TEMPLATE: &str = include_str!("../../assets/viewer/index.html");

#[cfg(viewer_js)]
const EMBEDDED_SCRIPT: Option<&str> = Some(include_str!(concat!(env!("OUT_DIR"), "/viewer.js")));
#[cfg(not(viewer_js))]
const EMBEDDED_SCRIPT: Option<&str> = None;

/// Largest `scene.glb` a page embeds (base64 makes the page 4/3 of it; browsers handle a few
/// hundred MB, not more).
pub const MAX_GLB_BYTES: u64 = 512 << 20;
/// Largest `report.json` or preview PNG a page embeds.
pub const MAX_SIDE_FILE_BYTES: u64 = 64 << 20;

/// How to get the script when no build has it.
pub const HOW_TO_GET: &str = "the viewer's script (three.js bundle) is not in this build: run \
scripts/setup (it installs npm three@0.187.0 and bundles assets/viewer/viewer.js into \
target/viewer/viewer.bundle.js) and rebuild, or point OBSCURANCE_VIEWER_JS (or --viewer-js) \
at that bundle";

/// The viewer's script: `explicit`, else `$OBSCURANCE_VIEWER_JS`, else the build's embedded
/// bundle, else the bundle in the source tree this binary was built from.
pub fn script(explicit: Option<&Path>) -> Result<String> {
    let from_env = std::env::var_os("OBSCURANCE_VIEWER_JS").map(PathBuf::from);
    if let Some(p) = explicit.map(Path::to_path_buf).or(from_env) {
        return read_text(&p, MAX_SIDE_FILE_BYTES);
    }
    if let Some(s) = EMBEDDED_SCRIPT {
        return Ok(s.to_owned());
    }
    let tree = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/viewer/viewer.bundle.js");
    if tree.is_file() {
        return read_text(&tree, MAX_SIDE_FILE_BYTES);
    }
    Err(Error::InvalidArgument(HOW_TO_GET.into()))
}

/// The page for the bake in `out_dir`, with `script` inlined. Needs `scene.glb`; the report
/// and the lightmap previews are shown when present.
pub fn page(out_dir: &Path, script: &str) -> Result<String> {
    let glb_path = out_dir.join("scene.glb");
    if !glb_path.is_file() {
        return Err(Error::InvalidArgument(format!(
            "{}: no scene.glb here; `view` takes the output directory of one scene's bake{}",
            out_dir.display(),
            batch_hint(out_dir)
        )));
    }
    let glb = read_bytes(&glb_path, MAX_GLB_BYTES)?;
    if glb.len() < 12 || &glb[..4] != b"glTF" {
        return Err(Error::parse(
            &glb_path,
            None,
            "not a binary glTF (GLB) file",
        ));
    }
    let report_path = out_dir.join("report.json");
    let report = if report_path.is_file() {
        let text = read_text(&report_path, MAX_SIDE_FILE_BYTES)?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Error::parse(&report_path, Some(e.line()), e.to_string()))?;
        value
    } else {
        serde_json::json!({})
    };
    let title = report
        .get("scene")
        .and_then(|s| s.as_str())
        .map(|s| {
            Path::new(s)
                .file_name()
                .map_or_else(|| s.to_owned(), |n| n.to_string_lossy().into_owned())
        })
        .unwrap_or_else(|| out_dir.display().to_string());
    // `<` only occurs inside JSON strings, where \u003c means the same: no `</script>` inside.
    let report_json = serde_json::to_string(&report)
        .unwrap_or_else(|_| "{}".into())
        .replace('<', "\\u003c");
    let png_url = |name: &str| -> Result<String> {
        let p = out_dir.join(name);
        if !p.is_file() {
            return Ok(String::new());
        }
        let bytes = read_bytes(&p, MAX_SIDE_FILE_BYTES)?;
        if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            return Err(Error::parse(&p, None, "not a PNG file"));
        }
        Ok(format!("data:image/png;base64,{}", b64(&bytes)))
    };
    let slots = [
        ("TITLE", html_escape(&title)),
        ("REPORT", report_json),
        // A multi-page lightmap (lightmap-K.png) shows its first page; the page says so.
        (
            "LIGHTMAP",
            first_png(&png_url, "lightmap.png", "lightmap-0.png")?,
        ),
        (
            "LIT",
            first_png(&png_url, "lightmap-lit.png", "lightmap-lit-0.png")?,
        ),
        ("GLB", b64(&glb)),
        // A `</script` inside the bundle would end the element early; `<\/` means the same
        // in JS strings, regular expressions and comments.
        ("SCRIPT", script.replace("</script", "<\\/script")),
    ];
    Ok(fill(TEMPLATE, &slots))
}

/// The data: URL of `single`, else of `page0` (the first page of a multi-page lightmap), else
/// empty.
fn first_png(
    png_url: &impl Fn(&str) -> Result<String>,
    single: &str,
    page0: &str,
) -> Result<String> {
    let url = png_url(single)?;
    if url.is_empty() {
        png_url(page0)
    } else {
        Ok(url)
    }
}

/// Write `out_dir/index.html` (atomically) and return its path.
pub fn write_page(out_dir: &Path, script: &str) -> Result<PathBuf> {
    let html = page(out_dir, script)?;
    let path = out_dir.join("index.html");
    super::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}

/// Serve `html` at `/` and `/index.html` on 127.0.0.1:`port` (0: any free port) until `stop`
/// is set, or after `max_requests` requests. Calls `on_listen` with the bound address first.
/// One connection at a time, a request head of at most 8 KiB read within 5 s, GET and HEAD
/// only, nothing from disk: a page for one person's browser, not a web server.
pub fn serve(
    html: &str,
    port: u16,
    max_requests: Option<u64>,
    stop: &AtomicBool,
    on_listen: impl FnOnce(SocketAddr),
) -> Result<u64> {
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let what = PathBuf::from(format!("http://{addr}"));
    let listener = TcpListener::bind(addr).map_err(|e| Error::io(&what, e))?;
    listener
        .set_nonblocking(true)
        .map_err(|e| Error::io(&what, e))?;
    on_listen(listener.local_addr().map_err(|e| Error::io(&what, e))?);
    let mut served = 0u64;
    while !stop.load(Ordering::Relaxed) && max_requests.is_none_or(|m| served < m) {
        match listener.accept() {
            Ok((stream, _)) => {
                // A client that misbehaves only loses its own request.
                let _ = answer(stream, html);
                served += 1;
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(25));
            }
            Err(e) => return Err(Error::io(&what, e)),
        }
    }
    Ok(served)
}

fn answer(mut stream: TcpStream, html: &str) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(5)))?;
    stream.set_write_timeout(Some(Duration::from_secs(30)))?;
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        if head.len() > 8192 {
            return respond(
                &mut stream,
                "431 Request Header Fields Too Large",
                "text/plain",
                b"",
                true,
            );
        }
        let n = stream.read(&mut buf)?;
        if n == 0 {
            return Ok(());
        }
        head.extend_from_slice(&buf[..n]);
    }
    let line = head.split(|&b| b == b'\r').next().unwrap_or_default();
    let line = String::from_utf8_lossy(line);
    let mut parts = line.split(' ');
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    let path = target.split('?').next().unwrap_or("");
    let with_body = method == "GET";
    match (method, path) {
        ("GET" | "HEAD", "/" | "/index.html") => respond(
            &mut stream,
            "200 OK",
            "text/html; charset=utf-8",
            html.as_bytes(),
            with_body,
        ),
        ("GET" | "HEAD", _) => respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            b"not found\n",
            with_body,
        ),
        _ => respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"GET or HEAD only\n",
            true,
        ),
    }
}

fn respond(
    stream: &mut TcpStream,
    status: &str,
    kind: &str,
    body: &[u8],
    with_body: bool,
) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    if with_body {
        stream.write_all(body)?;
    }
    stream.flush()
}

/// Fill `{{NAME}}` slots in one pass over the template, so slot-like text inside the values
/// (base64 never has braces; the script might) is never substituted again.
fn fill(template: &str, slots: &[(&str, String)]) -> String {
    let extra: usize = slots.iter().map(|(_, v)| v.len()).sum();
    let mut out = String::with_capacity(template.len() + extra);
    let mut rest = template;
    while let Some(i) = rest.find("{{") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 2..];
        match after.find("}}").and_then(|j| {
            slots
                .iter()
                .find(|(k, _)| *k == &after[..j])
                .map(|s| (j, s))
        }) {
            Some((j, (_, v))) => {
                out.push_str(v);
                rest = &after[j + 2..];
            }
            None => {
                out.push_str("{{");
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// Read a file of at most `max` bytes, checking the size before allocating.
fn read_bytes(path: &Path, max: u64) -> Result<Vec<u8>> {
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    if len > max {
        return Err(Error::parse(
            path,
            None,
            format!("{len} bytes is more than the viewer embeds ({max} bytes)"),
        ));
    }
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut out = Vec::with_capacity(len as usize);
    Read::by_ref(&mut f)
        .take(max + 1)
        .read_to_end(&mut out)
        .map_err(|e| Error::io(path, e))?;
    if out.len() as u64 > max {
        return Err(Error::parse(path, None, "grew while being read"));
    }
    Ok(out)
}

fn read_text(path: &Path, max: u64) -> Result<String> {
    String::from_utf8(read_bytes(path, max)?)
        .map_err(|_| Error::parse(path, None, "not UTF-8 text"))
}

/// For a batch bake's top folder: the scene folders inside it.
fn batch_hint(dir: &Path) -> String {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return String::new();
    };
    let mut subs: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("scene.glb").is_file())
        .map(|e| e.path().display().to_string())
        .collect();
    subs.sort();
    if subs.is_empty() {
        String::new()
    } else {
        format!(" (this looks like a batch bake: view {})", subs.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fill_substitutes_once_and_keeps_unknown_slots() {
        let s = fill(
            "a{{X}}b{{Y}}c{{Z}}",
            &[("X", "{{Y}}".into()), ("Y", "1".into())],
        );
        assert_eq!(s, "a{{Y}}b1c{{Z}}");
    }
}
