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

/// The server of `setup`'s folder, starting with its blob `m.sfc`.
fn serve_model(dir: &std::path::Path) -> Server {
    let model = dir.join("m.sfc");
    serve(&[
        "--assets",
        dir.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
    ])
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
    let server = serve_model(&dir);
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
    // A 405 says what is allowed, and sends the body it announces.
    let (status, headers, body) = request(&server.addr, "POST", "/");
    assert_eq!(status, "HTTP/1.1 405 Method Not Allowed");
    assert!(headers.contains("Allow: GET, HEAD"), "{headers}");
    assert!(headers.contains(&format!("Content-Length: {}", body.len())));
    assert_eq!(body, b"GET and HEAD only\n");
}

/// The raw answer to `send`, read to the end.
fn raw_answer(addr: &str, send: &[u8]) -> Vec<u8> {
    let mut s = TcpStream::connect(addr).unwrap();
    s.write_all(send).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    raw
}

/// A page of another site that made its name resolve to 127.0.0.1 (DNS
/// rebinding) sends its own name as Host: it gets 403, not the model. The
/// names of loopback itself, and no Host at all (a tool, not a browser), are
/// served.
#[test]
fn a_request_for_another_host_is_refused() {
    let (dir, _) = setup("view-host");
    let server = serve_model(&dir);
    let port = server.addr.rsplit(':').next().unwrap().to_string();
    let get = |host: Option<&str>| {
        let host = host.map_or(String::new(), |h| format!("Host: {h}\r\n"));
        let raw = raw_answer(
            &server.addr,
            format!("GET /model.sfc HTTP/1.1\r\n{host}\r\n").as_bytes(),
        );
        text(&raw).lines().next().unwrap_or("").to_string()
    };
    for foreign in [
        "evil.example".to_string(),
        format!("evil.example:{port}"),
        format!("localhost.evil.example:{port}"),
        format!("127.0.0.1:{port}.evil.example"),
        format!("localhost:{port}@evil.example"),
    ] {
        assert_eq!(get(Some(&foreign)), "HTTP/1.1 403 Forbidden", "{foreign}");
    }
    // Any port: an SSH tunnel (`ssh -L 9000:localhost:PORT`) puts its own.
    for ours in [
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        format!("LOCALHOST:{port}"),
        "localhost:9000".to_string(),
        "[::1]:9000".to_string(),
    ] {
        assert_eq!(get(Some(&ours)), "HTTP/1.1 200 OK", "{ours}");
    }
    assert_eq!(get(None), "HTTP/1.1 200 OK");
    // Two Host headers: which one names the server is unknown.
    let raw = raw_answer(
        &server.addr,
        format!("GET /model.sfc HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nHost: evil.example\r\n\r\n")
            .as_bytes(),
    );
    assert!(text(&raw).starts_with("HTTP/1.1 400 Bad Request"));
}

/// A request line or header past 8 KiB, or past 100 headers, is answered
/// 414 / 431, not cut and served; a request with a body is refused, and its
/// answer arrives whole (the unread body does not reset the connection).
#[test]
fn oversized_requests_and_bodies_get_an_error_status() {
    let (dir, _) = setup("view-large");
    let s = serve(&["--assets", dir.to_str().unwrap()]);
    let first = |send: Vec<u8>| {
        text(&raw_answer(&s.addr, &send))
            .lines()
            .next()
            .unwrap_or("")
            .to_string()
    };
    let long_line = format!("GET /viewer.js?{} HTTP/1.1\r\n\r\n", "a".repeat(1 << 20));
    assert_eq!(first(long_line.into_bytes()), "HTTP/1.1 414 URI Too Long");
    let long_header = format!("GET / HTTP/1.1\r\nX-Big: {}\r\n\r\n", "b".repeat(9000));
    assert_eq!(
        first(long_header.into_bytes()),
        "HTTP/1.1 431 Request Header Fields Too Large"
    );
    let many = format!("GET / HTTP/1.1\r\n{}\r\n", "X-A: 1\r\n".repeat(5000));
    assert_eq!(
        first(many.into_bytes()),
        "HTTP/1.1 431 Request Header Fields Too Large"
    );
    let mut with_body = b"GET /viewer.js HTTP/1.1\r\nContent-Length: 2097152\r\n\r\n".to_vec();
    with_body.extend(std::iter::repeat_n(b'x', 2 << 20));
    let raw = raw_answer(&s.addr, &with_body);
    let answer = text(&raw);
    assert!(answer.starts_with("HTTP/1.1 400 Bad Request"), "{answer}");
    assert!(
        answer.ends_with("a GET or HEAD takes no body\n"),
        "{answer}"
    );
    // `://` inside an ordinary path is no absolute form.
    assert_eq!(
        first(b"GET /x://y/viewer.js HTTP/1.1\r\n\r\n".to_vec()),
        "HTTP/1.1 404 Not Found"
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

    // A folder, and a device that never ends, as the model: named, not read.
    for (model, said) in [
        (dir.to_path_buf(), "it is a folder"),
        (std::path::PathBuf::from("/dev/zero"), "not a regular file"),
    ] {
        let out = with_model(&model);
        assert_eq!(out.status.code(), Some(2));
        assert!(text(&out.stderr).contains(said), "{}", text(&out.stderr));
    }
    // A module that is no WebAssembly, and one that is a link to /dev/zero.
    let fake = Scratch::new("view-errors-fake");
    std::fs::create_dir_all(&fake).unwrap();
    std::fs::write(fake.join("sfcomp_viewer.wasm"), b"<html>not found</html>").unwrap();
    let refused = |said: &str| {
        let out = sfcomp(&["view", "--port", "0", "--assets", fake.to_str().unwrap()]);
        assert_eq!(out.status.code(), Some(2));
        let err = text(&out.stderr);
        assert!(err.contains(said), "{err}");
    };
    refused("is no WebAssembly module");
    std::fs::remove_file(fake.join("sfcomp_viewer.wasm")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", fake.join("sfcomp_viewer.wasm")).unwrap();
    refused("not a regular file");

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
    let mut server = serve_model(&dir);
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
fn connections_past_the_cap_close_the_oldest_and_are_served_at_once() {
    use std::time::{Duration, Instant};
    let (dir, _) = setup("view-cap");
    let s = serve(&["--assets", &dir.display().to_string()]);
    // 64 clients (the cap) that connect and say nothing: they hold every
    // place, as clients that send a byte now and then would.
    let mut idle: Vec<TcpStream> = (0..64)
        .map(|_| TcpStream::connect(&s.addr).unwrap())
        .collect();
    // Every one of them has been taken (a request of its own is served).
    std::thread::sleep(Duration::from_millis(300));
    // A page's requests are answered at once all the same, each closing the
    // oldest idle connection to make room.
    for _ in 0..4 {
        let started = Instant::now();
        assert_eq!(request(&s.addr, "GET", "/").0, "HTTP/1.1 200 OK");
        assert!(
            started.elapsed() < Duration::from_secs(2),
            "{:?}",
            started.elapsed()
        );
    }
    let oldest = &mut idle[0];
    oldest
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut b = [0u8; 1];
    // Closed: end of stream (or a reset), not the timeout of an open one.
    let read = oldest.read(&mut b);
    assert!(
        match &read {
            Ok(n) => *n == 0,
            Err(e) => !matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ),
        },
        "the oldest idle connection was not closed to make room: {read:?}"
    );
}
