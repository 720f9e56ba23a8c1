//! `sfcomp view`: serves the live viewer on this machine's loopback.
//!
//! The page (viewer/web, compiled in) runs sfcomp-core as WebAssembly in the
//! browser; this command only hands out files: the page, its script, the
//! module from the viewer's asset folder (scripts/build-viewer.sh fills it)
//! and, with `--model`, the blob the page starts with. Nothing is computed
//! here: what flies on the page is the core, in the browser.

use crate::cli::error::Failure;
use clap::Args;
use sfcomp_core::blob::OwnedBlob;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Connections served at once; more wait, not yet accepted, in the system's
/// queue of the listening socket. A browser opens a few; without a cap,
/// clients that never finish their request held a thread and a descriptor
/// each until the server could accept no one.
pub const MAX_CONNECTIONS: usize = 64;

/// The time a client has to send its whole request (line and headers): a
/// timeout per read let a client that sends a byte every few seconds keep
/// its connection for hours.
pub const REQUEST_SECONDS: u64 = 10;

/// The time a response may take to be read by the client.
const RESPONSE_SECONDS: u64 = 60;

/// The module's file name in the asset folder.
pub const WASM: &str = "sfcomp_viewer.wasm";

const INDEX: &str = include_str!("../../../viewer/web/index.html");
const SCRIPT: &str = include_str!("../../../viewer/web/viewer.js");

/// `sfcomp view` options.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// Blob the page starts with (a file picker on the page loads others)
    #[arg(long, value_name = "M")]
    pub model: Option<PathBuf>,
    /// Port to listen on (0: any free port; the address is printed)
    #[arg(long, value_name = "P", default_value_t = 8300)]
    pub port: u16,
    /// Address to listen on; anything but loopback exposes the viewer to the network
    #[arg(long, default_value_t = IpAddr::V4(Ipv4Addr::LOCALHOST))]
    pub host: IpAddr,
    /// Folder holding sfcomp_viewer.wasm [default: target/viewer beside this binary's folder]
    #[arg(long, value_name = "DIR")]
    pub assets: Option<PathBuf>,
}

/// What the server hands out, read once at start.
struct Site {
    wasm: Vec<u8>,
    model: Option<(String, Vec<u8>)>,
}

/// The asset folder when none is given: `target/viewer` for a binary in
/// `target/release` or `target/debug`.
fn default_assets() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    Some(exe.parent()?.parent()?.join("viewer"))
}

fn read_site(args: &ViewArgs) -> Result<Site, Failure> {
    let dir = match &args.assets {
        Some(d) => d.clone(),
        None => default_assets().ok_or_else(|| {
            Failure::Input("cannot tell where this binary is: pass --assets DIR".into())
        })?,
    };
    let wasm_path = dir.join(WASM);
    let wasm = std::fs::read(&wasm_path).map_err(|e| {
        Failure::Input(format!(
            "the viewer's WebAssembly module {} cannot be read ({e}): build it with `bash scripts/build-viewer.sh`, or pass --assets DIR",
            wasm_path.display()
        ))
    })?;
    let model = match &args.model {
        None => None,
        Some(p) => Some((name_of(p), read_model(p)?)),
    };
    Ok(Site { wasm, model })
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map_or_else(|| "model.sfc".into(), |n| n.to_string_lossy().into_owned())
}

/// The blob, checked by the core's loader before anything is served.
fn read_model(p: &Path) -> Result<Vec<u8>, Failure> {
    let bytes = crate::input::read_file(p, crate::input::BLOB_BYTES)
        .map_err(|e| Failure::Input(format!("cannot read --model {}: {e}", p.display())))?;
    OwnedBlob::parse(&bytes).map_err(|e| {
        Failure::Refused(format!(
            "--model {}: blob rejected by the loader: {e}",
            p.display()
        ))
    })?;
    Ok(bytes)
}

/// Serves until interrupted (Ctrl-C: exit 130).
///
/// # Errors
/// A missing module or model file (exit 2), a refused blob (exit 3), an
/// address that cannot be bound (exit 1).
pub fn run(args: &ViewArgs) -> Result<(), Box<dyn std::error::Error>> {
    let site = Arc::new(read_site(args)?);
    let addr = SocketAddr::new(args.host, args.port);
    let listener = TcpListener::bind(addr)
        .map_err(|e| format!("cannot listen on {addr}: {e} (another --port?)"))?;
    let bound = listener.local_addr()?;
    // One write: whoever reads the address may close the pipe right after it.
    let mut banner = format!("viewer: http://{bound}/ (Ctrl-C to stop)\n");
    if let Some((name, bytes)) = &site.model {
        banner.push_str(&format!("model: {name} ({} bytes)\n", bytes.len()));
    }
    let mut out = std::io::stdout().lock();
    out.write_all(banner.as_bytes())?;
    out.flush()?;
    drop(out);
    let open = Arc::new(AtomicUsize::new(0));
    loop {
        while open.load(Ordering::Acquire) >= MAX_CONNECTIONS {
            std::thread::sleep(Duration::from_millis(10));
        }
        let stream = match listener.accept() {
            Ok((s, _)) => s,
            // Out of descriptors or memory (or a connection reset before it
            // was taken): wait a little instead of retrying in a busy loop.
            Err(_) => {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            }
        };
        open.fetch_add(1, Ordering::AcqRel);
        let site = Arc::clone(&site);
        let slot = Slot(Arc::clone(&open));
        // One thread per connection: a browser opens a few, each short-lived.
        // A thread that cannot be made (a limit on threads or memory) closes
        // that connection, not the server.
        let spawned = std::thread::Builder::new()
            .name("view-connection".into())
            .stack_size(256 << 10)
            .spawn(move || {
                let _slot = slot;
                let _ = serve(&stream, &site);
            });
        if spawned.is_err() {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// One connection's place among [`MAX_CONNECTIONS`], given back when its
/// thread ends, however it ends.
struct Slot(Arc<AtomicUsize>);

impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The stream, read and written within a deadline for the whole exchange
/// rather than for each call.
struct Deadline<'a> {
    stream: &'a TcpStream,
    until: Instant,
}

impl Deadline<'_> {
    fn left(&self) -> std::io::Result<Duration> {
        let left = self.until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                "the client took too long",
            ));
        }
        Ok(left)
    }
}

impl Read for Deadline<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.stream.set_read_timeout(Some(self.left()?))?;
        let mut s = self.stream;
        s.read(buf)
    }
}

impl Write for Deadline<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.stream.set_write_timeout(Some(self.left()?))?;
        let mut s = self.stream;
        s.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        let mut s = self.stream;
        s.flush()
    }
}

/// Answers one request (HTTP/1.1, GET and HEAD), then closes the connection.
fn serve(stream: &TcpStream, site: &Site) -> std::io::Result<()> {
    let mut reader = BufReader::new(Deadline {
        stream,
        until: Instant::now() + Duration::from_secs(REQUEST_SECONDS),
    });
    // The request line, then the headers up to the blank line (at most 64
    // of them, each at most 8 KiB), read as bytes: only the line is parsed.
    let mut line = Vec::new();
    if reader.by_ref().take(8192).read_until(b'\n', &mut line)? == 0 {
        return Ok(());
    }
    for _ in 0..64 {
        let mut h = Vec::new();
        let n = reader.by_ref().take(8192).read_until(b'\n', &mut h)?;
        if n == 0 || h.trim_ascii().is_empty() {
            break;
        }
    }
    let line = String::from_utf8(line).unwrap_or_default();
    let mut parts = line.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    // The absolute form (`http://host/path`) names the same path.
    let target = match target.split_once("://") {
        Some((_, rest)) => rest.find('/').map_or("/", |i| &rest[i..]),
        None => target,
    };
    let path = target.split(['?', '#']).next().unwrap_or("");
    let mut stream = Deadline {
        stream,
        until: Instant::now() + Duration::from_secs(RESPONSE_SECONDS),
    };
    if method.is_empty() || !target.starts_with('/') {
        return respond(
            &mut stream,
            "400 Bad Request",
            "text/plain",
            b"not an HTTP request line\n",
            &[],
            false,
        );
    }
    if method != "GET" && method != "HEAD" {
        return respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"GET only\n",
            &[],
            true,
        );
    }
    let head_only = method == "HEAD";
    match path {
        "/" | "/index.html" => respond(
            &mut stream,
            "200 OK",
            "text/html; charset=utf-8",
            INDEX.as_bytes(),
            &[],
            head_only,
        ),
        "/viewer.js" => respond(
            &mut stream,
            "200 OK",
            "text/javascript; charset=utf-8",
            SCRIPT.as_bytes(),
            &[],
            head_only,
        ),
        "/sfcomp_viewer.wasm" => respond(
            &mut stream,
            "200 OK",
            "application/wasm",
            &site.wasm,
            &[],
            head_only,
        ),
        "/model.sfc" => match &site.model {
            Some((name, bytes)) => respond(
                &mut stream,
                "200 OK",
                "application/octet-stream",
                bytes,
                &[("X-Sfcomp-Model", name)],
                head_only,
            ),
            None => respond(
                &mut stream,
                "404 Not Found",
                "text/plain",
                b"no --model given\n",
                &[],
                head_only,
            ),
        },
        _ => respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            b"not found\n",
            &[],
            head_only,
        ),
    }
}

fn respond(
    stream: &mut impl Write,
    status: &str,
    kind: &str,
    body: &[u8],
    extra: &[(&str, &str)],
    head_only: bool,
) -> std::io::Result<()> {
    let mut head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n",
        body.len()
    );
    for (k, v) in extra {
        // Header values are file names: keep them to printable ASCII.
        let v: String = v
            .chars()
            .filter(|c| c.is_ascii_graphic() || *c == ' ')
            .collect();
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes())?;
    if !head_only {
        stream.write_all(body)?;
    }
    stream.flush()
}
