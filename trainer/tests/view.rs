//! `sfcomp view` as a browser meets it: a real server on loopback, real HTTP.
//! (The page itself is tested in Chromium by scripts/viewer-test.sh.)

mod support;

use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::{EnvId, FeatureSet, ModelKind};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use support::{sfcomp, text, Scratch};

/// A scratch asset folder with a module file, and a valid blob (declared
/// before the server in each test, so removed after it stops).
fn setup(name: &str) -> (Scratch, Vec<u8>) {
    let dir = Scratch::new(name);
    std::fs::create_dir_all(&dir).unwrap();
    // The server hands the module out byte for byte; any bytes show that.
    std::fs::write(dir.join("sfcomp_viewer.wasm"), b"\0asm\x01\0\0\0module").unwrap();
    let meta = BlobMeta::new(
        ModelKind::Composition,
        EnvId::Pointmass2d,
        FeatureSet::Regular,
    );
    let blob = random_model(&meta.unwrap(), 2).unwrap().to_vec();
    std::fs::write(dir.join("m.sfc"), &blob).unwrap();
    (dir, blob)
}

struct Server {
    child: Child,
    addr: String,
    /// Kept open, as a terminal would be: the server may print more.
    stdout: Option<BufReader<std::process::ChildStdout>>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn serve(args: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(["view", "--port", "0"])
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    stdout.read_line(&mut line).unwrap();
    let addr = line
        .strip_prefix("viewer: http://")
        .and_then(|r| r.split('/').next())
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .to_string();
    Server {
        child,
        addr,
        stdout: Some(stdout),
    }
}

/// Status line, headers and body of one request.
fn request(addr: &str, method: &str, path: &str) -> (String, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    write!(s, "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw)
        .unwrap_or_else(|e| panic!("{method} {path}: {e}"));
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = text(&raw[..split]);
    let (status, headers) = head.split_once("\r\n").unwrap_or((&head, ""));
    (
        status.to_string(),
        headers.to_string(),
        raw[split + 4..].to_vec(),
    )
}

#[test]
fn it_serves_the_page_the_module_and_the_model() {
    let (dir, blob) = setup("view-serve");
    let model = dir.join("m.sfc");
    let server = serve(&[
        "--assets",
        dir.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
    ]);
    assert!(server.addr.starts_with("127.0.0.1:"), "{}", server.addr);
    let (status, headers, body) = request(&server.addr, "GET", "/");
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert!(headers.contains("Content-Type: text/html"));
    assert!(text(&body).contains("<script type=\"module\" src=\"viewer.js\">"));
    let (_, headers, body) = request(&server.addr, "GET", "/viewer.js?x=1");
    assert!(headers.contains("text/javascript"));
    assert!(text(&body).contains("sfc_step"));
    let (_, headers, body) = request(&server.addr, "GET", "/sfcomp_viewer.wasm");
    assert!(headers.contains("Content-Type: application/wasm"));
    assert_eq!(body, b"\0asm\x01\0\0\0module");
    let (_, headers, body) = request(&server.addr, "GET", "/model.sfc");
    assert!(headers.contains("X-Sfcomp-Model: m.sfc"), "{headers}");
    assert_eq!(body, blob);
    let (status, headers, body) = request(&server.addr, "HEAD", "/model.sfc");
    assert_eq!(status, "HTTP/1.1 200 OK");
    assert!(headers.contains(&format!("Content-Length: {}", blob.len())));
    assert!(body.is_empty());
    assert_eq!(
        request(&server.addr, "GET", "/../etc/passwd").0,
        "HTTP/1.1 404 Not Found"
    );
    assert_eq!(
        request(&server.addr, "POST", "/").0,
        "HTTP/1.1 405 Method Not Allowed"
    );
}

#[test]
fn without_a_model_the_page_asks_for_one() {
    let (dir, _) = setup("view-nomodel");
    let server = serve(&["--assets", dir.to_str().unwrap()]);
    assert_eq!(
        request(&server.addr, "GET", "/model.sfc").0,
        "HTTP/1.1 404 Not Found"
    );
    assert_eq!(request(&server.addr, "GET", "/").0, "HTTP/1.1 200 OK");
}

#[test]
fn a_missing_module_or_model_or_a_refused_blob_is_a_clear_error() {
    let (dir, blob) = setup("view-errors");
    let empty = Scratch::new("view-errors-empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = sfcomp(&["view", "--port", "0", "--assets", empty.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("sfcomp_viewer.wasm") && err.contains("bash scripts/build-viewer.sh"),
        "{err}"
    );

    let with_model = |model: &std::path::Path| {
        let (assets, model) = (dir.to_str().unwrap(), model.to_str().unwrap());
        sfcomp(&["view", "--port", "0", "--assets", assets, "--model", model])
    };
    let out = with_model(&dir.join("nope.sfc"));
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("cannot read --model"),
        "{}",
        text(&out.stderr)
    );

    let bad = dir.join("bad.sfc");
    std::fs::write(&bad, &blob[..500]).unwrap();
    let out = with_model(&bad);
    assert_eq!(out.status.code(), Some(3));
    let err = text(&out.stderr);
    assert!(
        err.contains("blob rejected by the loader: blob truncated"),
        "{err}"
    );
}

#[test]
fn a_port_in_use_is_named() {
    let (dir, _) = setup("view-port");
    let server = serve(&["--assets", dir.to_str().unwrap()]);
    let port = server.addr.rsplit(':').next().unwrap();
    let out = sfcomp(&["view", "--port", port, "--assets", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains(&format!("cannot listen on 127.0.0.1:{port}")));
}

#[test]
fn it_keeps_serving_after_whoever_read_the_address_closed_its_output() {
    let (dir, _) = setup("view-closed-stdout");
    let model = dir.join("m.sfc");
    let mut server = serve(&[
        "--assets",
        dir.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
    ]);
    // Close the pipe: the server prints nothing after its banner, so it lives on.
    server.stdout = None;
    std::thread::sleep(std::time::Duration::from_millis(200));
    assert_eq!(request(&server.addr, "GET", "/").0, "HTTP/1.1 200 OK");
}

/// The first line of what the server answers on `s` (after `send`).
fn answer(mut s: TcpStream, send: &[u8]) -> String {
    s.write_all(send).unwrap();
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    text(&raw).lines().next().unwrap_or("").to_string()
}

#[test]
fn a_request_line_that_is_not_http_gets_400_and_the_absolute_form_is_served() {
    let (dir, _) = setup("view-400");
    let s = serve(&["--assets", &dir.display().to_string()]);
    let c = || TcpStream::connect(&s.addr).unwrap();
    assert_eq!(
        answer(c(), b"\xff\xfe garbage\r\n\r\n"),
        "HTTP/1.1 400 Bad Request"
    );
    assert_eq!(answer(c(), b"\r\n\r\n"), "HTTP/1.1 400 Bad Request");
    let absolute = format!("GET http://{}/viewer.js HTTP/1.1\r\n\r\n", s.addr);
    assert_eq!(answer(c(), absolute.as_bytes()), "HTTP/1.1 200 OK");
}

#[test]
fn a_client_that_never_finishes_its_request_is_closed_at_the_deadline() {
    use std::time::{Duration, Instant};
    let (dir, _) = setup("view-slow");
    let s = serve(&["--assets", &dir.display().to_string()]);
    // A byte every half second, never the blank line that ends the headers:
    // a timeout per read would keep this connection open for hours.
    let mut slow = TcpStream::connect(&s.addr).unwrap();
    slow.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    slow.write_all(b"GET / HTTP/1.1\r\nX-Slow: ").unwrap();
    let started = Instant::now();
    let mut byte = [0u8; 1];
    let closed = loop {
        if started.elapsed() > Duration::from_secs(30) {
            break None;
        }
        // Another client is served meanwhile.
        if started.elapsed() < Duration::from_secs(2) {
            assert_eq!(request(&s.addr, "GET", "/").0, "HTTP/1.1 200 OK");
        }
        if slow.write_all(b"x").is_err() {
            break Some(started.elapsed());
        }
        match slow.read(&mut byte) {
            Ok(0) => break Some(started.elapsed()),
            Ok(_) => panic!("the server answered a request it has not had"),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => break Some(started.elapsed()),
        }
    };
    let closed = closed.expect("the slow client was still connected after 30 s");
    // REQUEST_SECONDS (10) after the connection, give or take a half-second step.
    assert!(
        closed >= Duration::from_secs(9) && closed < Duration::from_secs(20),
        "closed after {closed:?}"
    );
}

#[test]
fn connections_past_the_cap_wait_and_are_served_when_places_free() {
    use std::time::{Duration, Instant};
    let (dir, _) = setup("view-cap");
    let s = serve(&["--assets", &dir.display().to_string()]);
    // 64 clients (the cap) that connect and say nothing; the server has
    // taken them all once a request is no longer answered.
    let idle: Vec<TcpStream> = (0..64)
        .map(|_| TcpStream::connect(&s.addr).unwrap())
        .collect();
    let waiting = |what: &str| {
        let mut c = TcpStream::connect(&s.addr).unwrap();
        c.write_all(b"GET /viewer.js HTTP/1.1\r\n\r\n").unwrap();
        c.set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        let mut b = [0u8; 1];
        match c.read(&mut b) {
            Ok(1) => None,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Some(c)
            }
            other => panic!("{what}: {other:?}"),
        }
    };
    let deadline = Instant::now() + Duration::from_secs(5);
    let pending = loop {
        if let Some(c) = waiting("past the cap") {
            break c;
        }
        assert!(
            Instant::now() < deadline,
            "64 idle connections and every request answered"
        );
    };
    // Their places come back as they close: the waiting client is answered.
    drop(idle);
    assert_eq!(answer(pending, b""), "HTTP/1.1 200 OK");
    assert_eq!(request(&s.addr, "GET", "/").0, "HTTP/1.1 200 OK");
}
