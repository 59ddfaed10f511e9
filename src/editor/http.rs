//! A small HTTP/1.1 server on `std::net`: request line, headers and
//! `Content-Length` bodies with size caps, keep-alive, one thread per
//! connection. Enough for one local page talking to one process; no TLS, no
//! chunked bodies (refused), no pipelining beyond sequential keep-alive.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Largest request head (request line and headers) read, bytes.
pub const MAX_HEAD: usize = 16 * 1024;
/// Largest request body accepted, bytes (larger ones get 413 unread).
pub const MAX_BODY: usize = 1024 * 1024;
/// An idle keep-alive connection is closed after this long.
const IDLE: Duration = Duration::from_secs(30);

/// One parsed request.
#[derive(Clone, Debug, Default)]
pub struct Request {
    /// `GET`, `POST`, …
    pub method: String,
    /// The path without the query, percent-decoding not applied.
    pub path: String,
    /// Query parameters, percent-decoded.
    pub query: Vec<(String, String)>,
    /// Headers with lower-case names, in order.
    pub headers: Vec<(String, String)>,
    /// The body (at most [`MAX_BODY`] bytes).
    pub body: Vec<u8>,
}

impl Request {
    /// The first header of that (lower-case) name.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// The first query parameter of that name.
    pub fn param(&self, name: &str) -> Option<&str> {
        self.query
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

/// A response to send.
#[derive(Clone, Debug)]
pub struct Response {
    /// Status code.
    pub status: u16,
    /// `Content-Type`.
    pub content_type: &'static str,
    /// The body.
    pub body: Vec<u8>,
}

impl Response {
    /// A JSON response.
    pub fn json(status: u16, value: &serde_json::Value) -> Response {
        Response {
            status,
            content_type: "application/json",
            body: value.to_string().into_bytes(),
        }
    }

    /// A JSON error `{"error": message}`.
    pub fn error(status: u16, message: impl Into<String>) -> Response {
        Response::json(status, &serde_json::json!({ "error": message.into() }))
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        403 => "Forbidden",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        411 => "Length Required",
        413 => "Payload Too Large",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        501 => "Not Implemented",
        _ => "Status",
    }
}

/// What the connection loop does with a request head before reading its body.
pub enum HeadCheck {
    /// Read the body and call the handler.
    Accept,
    /// Answer this and close the connection without reading the body.
    Refuse(Response),
}

/// The application side of the server.
pub trait Handler: Send + Sync + 'static {
    /// Checks a request's head (method, path, headers; body still unread).
    fn check(&self, req: &Request) -> HeadCheck;
    /// Answers a checked request with its body.
    fn handle(&self, req: &Request) -> Response;
    /// Called once the answer to `req` is sent (e.g. to stop the server
    /// only after "stopped" reached the page).
    fn replied(&self, _req: &Request) {}
}

/// Why a request could not be read.
enum ReadError {
    /// The peer closed or went idle between requests: close quietly.
    Closed,
    /// Answer with this and close.
    Reply(Response),
}

fn percent_decode(s: &str) -> String {
    let hex = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'+', _, _) => out.push(b' '),
            (b'%', Some(h), Some(l)) => {
                out.push(h * 16 + l);
                i += 2;
            }
            (c, _, _) => out.push(c),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

fn parse_target(target: &str) -> (String, Vec<(String, String)>) {
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let query = query
        .split('&')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let (k, v) = p.split_once('=').unwrap_or((p, ""));
            (percent_decode(k), percent_decode(v))
        })
        .collect();
    (path.to_string(), query)
}

/// Reads one line of the head, counting it against the head budget.
fn read_line(r: &mut BufReader<TcpStream>, budget: &mut usize) -> Result<String, ReadError> {
    let mut line = Vec::new();
    let n = r
        .by_ref()
        .take(*budget as u64 + 1)
        .read_until(b'\n', &mut line)
        .map_err(|_| ReadError::Closed)?;
    if n == 0 {
        return Err(ReadError::Closed);
    }
    if n > *budget || !line.ends_with(b"\n") {
        return Err(ReadError::Reply(Response::error(
            431,
            format!("the request head is longer than {MAX_HEAD} bytes"),
        )));
    }
    *budget -= n;
    while line.last().is_some_and(|c| *c == b'\n' || *c == b'\r') {
        line.pop();
    }
    String::from_utf8(line)
        .map_err(|_| ReadError::Reply(Response::error(400, "the request head is not UTF-8")))
}

fn read_head(r: &mut BufReader<TcpStream>) -> Result<Request, ReadError> {
    let mut budget = MAX_HEAD;
    let mut first = read_line(r, &mut budget)?;
    // Tolerate blank lines between keep-alive requests (RFC 9112 2.2).
    while first.is_empty() {
        first = read_line(r, &mut budget)?;
    }
    let bad = |m: &str| ReadError::Reply(Response::error(400, m.to_string()));
    let mut parts = first.split(' ');
    let (Some(method), Some(target), Some(version), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad("the request line is not `METHOD TARGET HTTP/1.1`"));
    };
    if !version.starts_with("HTTP/1.") {
        return Err(bad("only HTTP/1.x is served"));
    }
    let (path, query) = parse_target(target);
    let mut headers = Vec::new();
    loop {
        let line = read_line(r, &mut budget)?;
        if line.is_empty() {
            break;
        }
        let (k, v) = line
            .split_once(':')
            .ok_or_else(|| bad("a header line has no `:`"))?;
        headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
    }
    Ok(Request {
        method: method.to_string(),
        path,
        query,
        headers,
        body: Vec::new(),
    })
}

fn write_response(stream: &mut TcpStream, resp: &Response, close: bool) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nX-Frame-Options: DENY\r\nReferrer-Policy: no-referrer\r\nConnection: {}\r\n\r\n",
        resp.status,
        reason(resp.status),
        resp.content_type,
        resp.body.len(),
        if close { "close" } else { "keep-alive" }
    );
    stream.write_all(head.as_bytes())?;
    stream.write_all(&resp.body)?;
    stream.flush()
}

/// Answers, then closes without reading the rest of what the peer sends; a
/// short bounded drain lets the answer arrive before the close resets the
/// connection.
fn refuse_and_close(stream: &mut TcpStream, resp: &Response) {
    let _ = write_response(stream, resp, true);
    let _ = stream.shutdown(Shutdown::Write);
    let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
    let mut sink = [0u8; 16 * 1024];
    let mut drained = 0;
    while drained < 256 * 1024 {
        match stream.read(&mut sink) {
            Ok(0) | Err(_) => break,
            Ok(n) => drained += n,
        }
    }
}

fn serve_connection(stream: TcpStream, handler: &dyn Handler) {
    let _ = stream.set_read_timeout(Some(IDLE));
    let _ = stream.set_nodelay(true);
    let Ok(mut out) = stream.try_clone() else {
        return;
    };
    let mut reader = BufReader::new(stream);
    loop {
        let mut req = match read_head(&mut reader) {
            Ok(r) => r,
            Err(ReadError::Closed) => return,
            Err(ReadError::Reply(resp)) => return refuse_and_close(&mut out, &resp),
        };
        if req.header("transfer-encoding").is_some() {
            let resp = Response::error(
                501,
                "chunked request bodies are not supported; send Content-Length",
            );
            return refuse_and_close(&mut out, &resp);
        }
        if let HeadCheck::Refuse(resp) = handler.check(&req) {
            return refuse_and_close(&mut out, &resp);
        }
        let len = match req.header("content-length").map(str::parse::<usize>) {
            None => 0,
            Some(Ok(n)) => n,
            Some(Err(_)) => {
                let resp = Response::error(400, "Content-Length is not a number");
                return refuse_and_close(&mut out, &resp);
            }
        };
        if len > MAX_BODY {
            let resp = Response::error(
                413,
                format!("the request body has {len} bytes; the limit is {MAX_BODY}"),
            );
            return refuse_and_close(&mut out, &resp);
        }
        let mut body = vec![0u8; len];
        if reader.read_exact(&mut body).is_err() {
            return;
        }
        req.body = body;
        let close = req
            .header("connection")
            .is_some_and(|c| c.eq_ignore_ascii_case("close"));
        let resp = handler.handle(&req);
        let sent = write_response(&mut out, &resp, close);
        handler.replied(&req);
        if sent.is_err() || close {
            return;
        }
    }
}

/// A bound listener and its stop flag.
pub struct Server {
    listener: TcpListener,
    stop: Arc<AtomicBool>,
}

impl Server {
    /// Binds 127.0.0.1 on `port` (0 = any free port).
    pub fn bind(port: u16) -> std::io::Result<Server> {
        Ok(Server {
            listener: TcpListener::bind(("127.0.0.1", port))?,
            stop: Arc::new(AtomicBool::new(false)),
        })
    }

    /// The port actually bound.
    pub fn port(&self) -> u16 {
        self.listener.local_addr().map(|a| a.port()).unwrap_or(0)
    }

    /// A handle that stops [`run`](Self::run) from any thread.
    pub fn stopper(&self) -> Stopper {
        Stopper {
            stop: self.stop.clone(),
            port: self.port(),
        }
    }

    /// Accepts connections until stopped, one thread each.
    pub fn run(self, handler: Arc<dyn Handler>) {
        for conn in self.listener.incoming() {
            if self.stop.load(Ordering::SeqCst) {
                break;
            }
            let Ok(stream) = conn else { continue };
            let h = handler.clone();
            let _ = std::thread::Builder::new()
                .name("editor-conn".into())
                .spawn(move || serve_connection(stream, &*h));
        }
    }
}

/// Stops a running [`Server`].
#[derive(Clone, Debug)]
pub struct Stopper {
    stop: Arc<AtomicBool>,
    port: u16,
}

impl Stopper {
    /// Sets the flag and wakes the accept loop with a connection to itself.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = TcpStream::connect(("127.0.0.1", self.port));
    }

    /// True once stopped.
    pub fn is_stopped(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn targets_and_percent_decoding() {
        let (p, q) = parse_target("/api/x?token=ab%2Fc&n=1+2&flag");
        assert_eq!(p, "/api/x");
        assert_eq!(
            q,
            vec![
                ("token".into(), "ab/c".into()),
                ("n".into(), "1 2".into()),
                ("flag".into(), "".into())
            ]
        );
        assert_eq!(percent_decode("%zz%4"), "%zz%4");
        assert_eq!(percent_decode("%41%42"), "AB");
    }
}
