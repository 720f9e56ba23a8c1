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
use std::net::{IpAddr, Ipv4Addr, Shutdown, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Connections served at once. A browser opens a few; without a cap,
/// clients that never finish their request held a thread and a descriptor
/// each until the server could accept no one. At the cap a new connection
/// closes the oldest one instead of waiting behind it: clients that hold
/// their places (slowly, or never finishing) cannot keep a page from loading,
/// and a browser's own requests take milliseconds.
pub const MAX_CONNECTIONS: usize = 64;

/// The largest request line, and the largest header line: past them the
/// answer is 414 or 431, not a cut request served.
const LINE_BYTES: usize = 8192;

/// The most header lines a request may have (431 past them).
const MAX_HEADERS: usize = 100;

/// The largest module read from the asset folder (a built viewer is a few
/// MiB; a link to /dev/zero would be read until memory runs out).
const WASM_BYTES: u64 = 64 << 20;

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
    let wasm = crate::input::regular_file(&wasm_path)
        .and_then(|()| crate::input::read_file(&wasm_path, WASM_BYTES))
        .map_err(|e| {
            Failure::Input(format!(
                "the viewer's WebAssembly module {} cannot be read ({e}): build it with `bash scripts/build-viewer.sh`, or pass --assets DIR",
                wasm_path.display()
            ))
        })?;
    if !wasm.starts_with(b"\0asm") {
        return Err(Failure::Input(format!(
            "{} is no WebAssembly module (it does not start with \\0asm): build it with `bash scripts/build-viewer.sh`",
            wasm_path.display()
        )));
    }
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
    let bytes = crate::input::regular_file(p)
        .and_then(|()| crate::input::read_file(p, crate::input::BLOB_BYTES))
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
    if !bound.ip().is_loopback() {
        crate::errln!(
            "warning: --host {} is not loopback: anyone who can reach this machine on port {} \
             can load the viewer and the model",
            bound.ip(),
            bound.port()
        );
    }
    // One write: whoever reads the address may close the pipe right after it.
    let mut banner = format!("viewer: http://{bound}/ (Ctrl-C to stop)\n");
    if let Some((name, bytes)) = &site.model {
        banner.push_str(&format!("model: {name} ({} bytes)\n", bytes.len()));
    }
    let mut out = std::io::stdout().lock();
    out.write_all(banner.as_bytes())?;
    out.flush()?;
    drop(out);
    let open = Arc::new(Mutex::new(Open::default()));
    loop {
        // Closed connections leave within moments; a hard bound on threads
        // meanwhile.
        while lock(&open).streams.len() >= 2 * MAX_CONNECTIONS {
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
        let Ok(handle) = stream.try_clone() else {
            continue;
        };
        let id = lock(&open).add(handle);
        let site = Arc::clone(&site);
        let slot = Slot {
            open: Arc::clone(&open),
            id,
        };
        // One thread per connection: a browser opens a few, each short-lived.
        // A thread that cannot be made (a limit on threads or memory) closes
        // that connection, not the server.
        let spawned = std::thread::Builder::new()
            .name("view-connection".into())
            .stack_size(256 << 10)
            .spawn(move || {
                let _slot = slot;
                let _ = serve(&stream, &site, bound);
            });
        if spawned.is_err() {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// The connections being served, oldest first, each with whether it was
/// closed to make room (its thread has yet to notice).
#[derive(Default)]
struct Open {
    next: u64,
    streams: Vec<(u64, TcpStream, bool)>,
}

impl Open {
    /// Registers a connection; at the cap, first closes the oldest one still
    /// open (its thread then ends and unregisters it).
    fn add(&mut self, stream: TcpStream) -> u64 {
        let live = self.streams.iter().filter(|c| !c.2).count();
        if live >= MAX_CONNECTIONS {
            if let Some(oldest) = self.streams.iter_mut().find(|c| !c.2) {
                let _ = oldest.1.shutdown(Shutdown::Both);
                oldest.2 = true;
            }
        }
        self.next += 1;
        self.streams.push((self.next, stream, false));
        self.next
    }
}

fn lock(open: &Mutex<Open>) -> MutexGuard<'_, Open> {
    open.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// One connection's place among [`MAX_CONNECTIONS`], given back when its
/// thread ends, however it ends.
struct Slot {
    open: Arc<Mutex<Open>>,
    id: u64,
}

impl Drop for Slot {
    fn drop(&mut self) {
        lock(&self.open).streams.retain(|c| c.0 != self.id);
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

/// What a client's request turned out to be.
enum Request {
    /// A request line and headers within the limits.
    Read {
        line: Vec<u8>,
        /// The `Host` header, if any.
        host: Option<String>,
        /// Whether a body was announced (`Content-Length` above 0, or
        /// `Transfer-Encoding`).
        body: bool,
    },
    /// The connection closed before a request.
    Nothing,
    /// Past [`LINE_BYTES`] or [`MAX_HEADERS`], or two `Host` headers: the
    /// status to answer.
    TooLarge(&'static str),
}

/// The request line, then the headers up to the blank line, read as bytes.
fn read_request(reader: &mut impl BufRead) -> std::io::Result<Request> {
    let mut line = Vec::new();
    let n = reader
        .by_ref()
        .take(LINE_BYTES as u64 + 1)
        .read_until(b'\n', &mut line)?;
    if n == 0 {
        return Ok(Request::Nothing);
    }
    if !line.ends_with(b"\n") && line.len() > LINE_BYTES {
        return Ok(Request::TooLarge("414 URI Too Long"));
    }
    let (mut host, mut body, mut hosts) = (None, false, 0);
    for _ in 0..MAX_HEADERS {
        let mut h = Vec::new();
        reader
            .by_ref()
            .take(LINE_BYTES as u64 + 1)
            .read_until(b'\n', &mut h)?;
        if !h.ends_with(b"\n") && h.len() > LINE_BYTES {
            return Ok(Request::TooLarge("431 Request Header Fields Too Large"));
        }
        if h.trim_ascii().is_empty() {
            if hosts > 1 {
                // RFC 9112: which one names the server is unknown.
                return Ok(Request::TooLarge("400 Bad Request"));
            }
            return Ok(Request::Read { line, host, body });
        }
        let h = String::from_utf8_lossy(&h);
        if let Some((name, value)) = h.split_once(':') {
            let (name, value) = (name.trim().to_ascii_lowercase(), value.trim());
            match name.as_str() {
                "host" => {
                    hosts += 1;
                    host = Some(value.to_ascii_lowercase());
                }
                "content-length" => body |= value != "0",
                "transfer-encoding" => body = true,
                _ => {}
            }
        }
    }
    Ok(Request::TooLarge("431 Request Header Fields Too Large"))
}

/// Whether a `Host` header names this server by a loopback name: on a
/// loopback address only `localhost`, `127.0.0.1`, `[::1]` or the address it
/// listens on, with any port (an SSH tunnel or an editor's port forwarding
/// puts its own). A page of another site that made its name resolve to
/// 127.0.0.1 (DNS rebinding) sends its own name, and must not read the
/// model. Off loopback the viewer is exposed on purpose (`--host`), by
/// whatever name reaches it.
fn host_allowed(host: &str, bound: SocketAddr) -> bool {
    if !bound.ip().is_loopback() {
        return true;
    }
    let name = match host.rsplit_once(':') {
        // `[::1]` has colons of its own; a port is digits after the last one.
        Some((n, p)) if !p.contains(']') => {
            if p.is_empty() || !p.bytes().all(|b| b.is_ascii_digit()) {
                return false;
            }
            n
        }
        _ => host,
    };
    let own = match bound.ip() {
        IpAddr::V4(ip) => ip.to_string(),
        IpAddr::V6(ip) => format!("[{ip}]"),
    };
    matches!(name, "localhost" | "127.0.0.1" | "[::1]") || name == own
}

/// Answers one request (HTTP/1.1, GET and HEAD), then closes the connection.
fn serve(stream: &TcpStream, site: &Site, bound: SocketAddr) -> std::io::Result<()> {
    let mut reader = BufReader::new(Deadline {
        stream,
        until: Instant::now() + Duration::from_secs(REQUEST_SECONDS),
    });
    let request = read_request(&mut reader)?;
    let mut out = Deadline {
        stream,
        until: Instant::now() + Duration::from_secs(RESPONSE_SECONDS),
    };
    let answered = answer(&mut out, site, bound, request);
    // What the client sent past its request (a body) would make the close a
    // reset, which can cut the answer short in the client: the write side is
    // closed first and the rest read away, for a moment.
    let _ = stream.shutdown(Shutdown::Write);
    let drain = Instant::now() + Duration::from_secs(2);
    let mut rest = reader.into_inner();
    rest.until = drain;
    let _ = std::io::copy(&mut rest.take(16 << 20), &mut std::io::sink());
    answered
}

fn answer(
    stream: &mut impl Write,
    site: &Site,
    bound: SocketAddr,
    request: Request,
) -> std::io::Result<()> {
    let text = |stream: &mut dyn Write, status: &str, body: &[u8], extra: &[(&str, &str)]| {
        respond(stream, status, "text/plain", body, extra, false)
    };
    let (line, host, body) = match request {
        Request::Nothing => return Ok(()),
        Request::TooLarge(status) => return text(stream, status, b"request too large\n", &[]),
        Request::Read { line, host, body } => (line, host, body),
    };
    let line = String::from_utf8(line).unwrap_or_default();
    let mut parts = line.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    // The absolute form (`http://host/path`) names the same path.
    let target = match target.split_once("://") {
        Some((_, rest)) if !target.starts_with('/') => rest.find('/').map_or("/", |i| &rest[i..]),
        _ => target,
    };
    let path = target.split(['?', '#']).next().unwrap_or("");
    if method.is_empty() || !target.starts_with('/') {
        return text(
            stream,
            "400 Bad Request",
            b"not an HTTP request line\n",
            &[],
        );
    }
    if let Some(h) = host.as_deref().filter(|h| !host_allowed(h, bound)) {
        let message = format!(
            "this viewer answers to localhost, 127.0.0.1 and [::1] (with a port), not to {h}\n"
        );
        return text(stream, "403 Forbidden", message.as_bytes(), &[]);
    }
    if method != "GET" && method != "HEAD" {
        return text(
            stream,
            "405 Method Not Allowed",
            b"GET and HEAD only\n",
            &[("Allow", "GET, HEAD")],
        );
    }
    if body {
        return text(
            stream,
            "400 Bad Request",
            b"a GET or HEAD takes no body\n",
            &[],
        );
    }
    let head_only = method == "HEAD";
    match path {
        "/" | "/index.html" => respond(
            stream,
            "200 OK",
            "text/html; charset=utf-8",
            INDEX.as_bytes(),
            &[],
            head_only,
        ),
        "/viewer.js" => respond(
            stream,
            "200 OK",
            "text/javascript; charset=utf-8",
            SCRIPT.as_bytes(),
            &[],
            head_only,
        ),
        "/sfcomp_viewer.wasm" => respond(
            stream,
            "200 OK",
            "application/wasm",
            &site.wasm,
            &[],
            head_only,
        ),
        "/model.sfc" => match &site.model {
            Some((name, bytes)) => respond(
                stream,
                "200 OK",
                "application/octet-stream",
                bytes,
                &[("X-Sfcomp-Model", name)],
                head_only,
            ),
            None => respond(
                stream,
                "404 Not Found",
                "text/plain",
                b"no --model given\n",
                &[],
                head_only,
            ),
        },
        _ => respond(
            stream,
            "404 Not Found",
            "text/plain",
            b"not found\n",
            &[],
            head_only,
        ),
    }
}

fn respond(
    stream: &mut (impl Write + ?Sized),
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
