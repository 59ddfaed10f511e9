//! The tests' one HTTP/1.1 client and one WebDriver client: headless
//! Chromium driven through chromedriver, with real pointer and key actions,
//! for the editor's page and OctoPrint's web UI.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

// ---------- HTTP/1.1 ----------

/// Status and body of one response (a chunked body already joined).
pub struct Reply {
    pub status: u16,
    pub body: Vec<u8>,
}

impl Reply {
    /// The body as JSON; a panic with the start of the body when it is not.
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "not JSON ({e}): {}",
                String::from_utf8_lossy(&self.body[..self.body.len().min(400)])
            )
        })
    }

    /// The response once all of it has arrived (by Content-Length or the
    /// last chunk); `None` while more is to come.
    fn complete(raw: &[u8]) -> Option<Reply> {
        let end = find(raw, b"\r\n\r\n")?;
        let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
        let length = head
            .lines()
            .find_map(|l| l.strip_prefix("content-length:"))
            .and_then(|v| v.trim().parse::<usize>().ok());
        match length {
            Some(n) if raw.len() >= end + 4 + n => Reply::parse(&raw[..end + 4 + n]).ok(),
            Some(_) => None,
            None if head.contains("transfer-encoding: chunked") => {
                dechunk(&raw[end + 4..])?;
                Reply::parse(raw).ok()
            }
            None => None,
        }
    }

    fn parse(raw: &[u8]) -> std::io::Result<Reply> {
        let bad = |m: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, m.to_string());
        let end = find(raw, b"\r\n\r\n").ok_or_else(|| bad("no header end"))?;
        let head = String::from_utf8_lossy(&raw[..end]).to_ascii_lowercase();
        let status = head
            .split_whitespace()
            .nth(1)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad("no status"))?;
        let mut body = raw[end + 4..].to_vec();
        if head.contains("transfer-encoding: chunked") {
            body = dechunk(&body).ok_or_else(|| bad("bad chunked body"))?;
        }
        Ok(Reply { status, body })
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn dechunk(mut b: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    loop {
        let eol = find(b, b"\r\n")?;
        let size_text = std::str::from_utf8(&b[..eol]).ok()?;
        let size = usize::from_str_radix(size_text.split(';').next()?.trim(), 16).ok()?;
        b = &b[eol + 2..];
        if size == 0 {
            return Some(out);
        }
        out.extend_from_slice(b.get(..size)?);
        b = b.get(size + 2..)?;
    }
}

/// One request to 127.0.0.1 (`Connection: close`; `Host` added unless given),
/// read as far as the headers say: chromedriver keeps connections open, so
/// reading to the end is not enough.
pub fn http(
    port: u16,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &[u8],
) -> std::io::Result<Reply> {
    let mut stream = TcpStream::connect(("127.0.0.1", port))?;
    stream.set_read_timeout(Some(Duration::from_secs(300)))?;
    let mut head = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
    if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("host")) {
        head.push_str(&format!("Host: 127.0.0.1:{port}\r\n"));
    }
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str(&format!("Content-Length: {}\r\n\r\n", body.len()));
    stream.write_all(head.as_bytes())?;
    stream.write_all(body)?;
    read_reply(&mut stream)
}

/// Reads one response from a stream a request was written to.
pub fn read_reply(stream: &mut TcpStream) -> std::io::Result<Reply> {
    let mut raw = Vec::new();
    let mut chunk = vec![0u8; 1 << 16];
    loop {
        if let Some(r) = Reply::complete(&raw) {
            return Ok(r);
        }
        // A signal for another test's child process may interrupt the read.
        let n = match stream.read(&mut chunk) {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            r => r?,
        };
        if n == 0 {
            return Reply::parse(&raw);
        }
        raw.extend_from_slice(&chunk[..n]);
    }
}

/// A port nothing listens on now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

// ---------- WebDriver ----------

/// The W3C WebDriver element key.
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

/// Headless Chromium in one WebDriver session. Dropping it ends the session
/// and stops the driver and the browser.
pub struct Browser {
    driver: Child,
    port: u16,
    session: String,
    /// Chromium's own process: a killed driver leaves it running.
    chromium_pid: Option<u32>,
    _profile: tempfile::TempDir,
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let path = format!("/session/{}", self.session);
            let _ = http(self.port, "DELETE", &path, &[], b"");
        }
        if let Some(pid) = self.chromium_pid {
            if Path::new(&format!("/proc/{pid}")).exists() {
                let _ = Command::new("kill").arg(pid.to_string()).status();
            }
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

impl Browser {
    /// A 1280×800 headless window, or `None` (skipped with a reason) when
    /// chromium or chromedriver is absent; a panic under
    /// `VARILAYER_REQUIRE_SLICERS=1`.
    pub fn start() -> Option<Browser> {
        let chromium = crate::util::slicer("chromium")?;
        let chromedriver = crate::util::slicer("chromedriver")?;
        let port = free_port();
        let driver = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromedriver");
        // From here on, dropping `b` stops whatever was started.
        let mut b = Browser {
            driver,
            port,
            session: String::new(),
            chromium_pid: None,
            _profile: crate::util::tempdir(),
        };
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chromium.to_string_lossy(),
                "args": ["--headless", "--no-sandbox", "--disable-gpu", "--window-size=1280,800",
                         format!("--user-data-dir={}", b._profile.path().display()),
                         "--disable-background-networking", "--disable-component-update",
                         "--disable-sync", "--no-first-run", "--disable-dev-shm-usage"]
            }
        }}});
        let until = Instant::now() + Duration::from_secs(60);
        loop {
            let ready = http(port, "GET", "/status", &[], b"")
                .is_ok_and(|r| r.status == 200 && r.json()["value"]["ready"] == json!(true));
            if ready {
                break;
            }
            assert!(Instant::now() < until, "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        let r = http(
            port,
            "POST",
            "/session",
            &[("Content-Type", "application/json")],
            caps.to_string().as_bytes(),
        )
        .expect("chromedriver answers");
        let v = r.json();
        b.session = v["value"]["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no WebDriver session: {v}"))
            .to_string();
        b.chromium_pid = v["value"]["capabilities"]["goog:processID"]
            .as_u64()
            .map(|p| p as u32);
        Some(b)
    }

    /// One command of the session (`path` after `/session/ID`); its `value`.
    /// A panic when the driver reports an error.
    pub fn cmd(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        let send = || {
            http(
                self.port,
                method,
                &format!("/session/{}{path}", self.session),
                &[("Content-Type", "application/json")],
                body.as_bytes(),
            )
        };
        // A loaded machine can make chromedriver drop a connection without a
        // reply (seen on screenshots); reading the page again is harmless.
        let mut r = send();
        for _ in 0..3 {
            if r.is_ok() || method != "GET" {
                break;
            }
            std::thread::sleep(Duration::from_secs(1));
            r = send();
        }
        let r = r.unwrap_or_else(|e| panic!("WebDriver {method} {path}: {e}"));
        let v = r.json();
        assert_eq!(r.status, 200, "WebDriver {method} {path}: {v}");
        v["value"].clone()
    }

    pub fn goto(&self, url: &str) {
        self.cmd("POST", "/url", Some(json!({ "url": url })));
    }

    /// The elements matching a CSS selector, in document order.
    pub fn find_all(&self, css: &str) -> Vec<String> {
        let v = self.cmd(
            "POST",
            "/elements",
            Some(json!({"using": "css selector", "value": css})),
        );
        v.as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|e| e[ELEMENT].as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    }

    /// The first element matching a CSS selector; a panic when there is none.
    pub fn find(&self, css: &str) -> String {
        self.find_all(css)
            .into_iter()
            .next()
            .unwrap_or_else(|| panic!("no {css} in the page"))
    }

    /// The first element matching `css`, waiting up to `secs` for it.
    pub fn wait_for(&self, css: &str, secs: u64) -> String {
        let until = Instant::now() + Duration::from_secs(secs);
        loop {
            if let Some(e) = self.find_all(css).into_iter().next() {
                return e;
            }
            assert!(Instant::now() < until, "no {css} in the page");
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    pub fn click(&self, element: &str) {
        self.cmd(
            "POST",
            &format!("/element/{element}/click"),
            Some(json!({})),
        );
    }

    pub fn clear(&self, element: &str) {
        self.cmd(
            "POST",
            &format!("/element/{element}/clear"),
            Some(json!({})),
        );
    }

    /// Types into an element as keystrokes.
    pub fn type_into(&self, element: &str, text: &str) {
        self.cmd(
            "POST",
            &format!("/element/{element}/value"),
            Some(json!({ "text": text })),
        );
    }

    /// A DOM property (e.g. an input's `value`, as the user sees it).
    pub fn property(&self, element: &str, name: &str) -> Value {
        self.cmd("GET", &format!("/element/{element}/property/{name}"), None)
    }

    /// An attribute, empty when absent.
    pub fn attribute(&self, element: &str, name: &str) -> String {
        self.cmd("GET", &format!("/element/{element}/attribute/{name}"), None)
            .as_str()
            .unwrap_or("")
            .to_string()
    }

    /// The rendered text, as the user reads it.
    pub fn text(&self, element: &str) -> String {
        self.cmd("GET", &format!("/element/{element}/text"), None)
            .as_str()
            .unwrap_or_default()
            .to_string()
    }

    /// x, y, width, height in viewport pixels.
    pub fn rect(&self, element: &str) -> (f64, f64, f64, f64) {
        let v = self.cmd("GET", &format!("/element/{element}/rect"), None);
        let g = |k: &str| v[k].as_f64().unwrap();
        (g("x"), g("y"), g("width"), g("height"))
    }

    /// Performs input sources' actions, then releases everything.
    pub fn actions(&self, sources: Value) {
        self.cmd("POST", "/actions", Some(json!({ "actions": sources })));
        self.cmd("DELETE", "/actions", None);
    }

    /// Presses and releases `key` `times` times.
    pub fn keys(&self, key: &str, times: usize) {
        let mut steps = Vec::new();
        for _ in 0..times {
            steps.push(json!({"type": "keyDown", "value": key}));
            steps.push(json!({"type": "keyUp", "value": key}));
        }
        self.actions(json!([{"type": "key", "id": "kbd", "actions": steps}]));
    }

    /// A real mouse drag in viewport coordinates, in 12 moves, with a
    /// modifier key (e.g. Shift, `\u{E008}`) held throughout when given.
    pub fn drag(&self, button: u8, from: (f64, f64), to: (f64, f64), key: Option<&str>) {
        let mut steps = vec![
            json!({"type": "pointerMove", "duration": 0, "origin": "viewport", "x": from.0.round() as i64, "y": from.1.round() as i64}),
            json!({"type": "pointerDown", "button": button}),
        ];
        for k in 1..=12 {
            let t = k as f64 / 12.0;
            let x = from.0 + (to.0 - from.0) * t;
            let y = from.1 + (to.1 - from.1) * t;
            steps.push(json!({"type": "pointerMove", "duration": 25, "origin": "viewport", "x": x.round() as i64, "y": y.round() as i64}));
        }
        steps.push(json!({"type": "pointerUp", "button": button}));
        let mouse = |actions: Vec<Value>| json!({"type": "pointer", "id": "mouse", "parameters": {"pointerType": "mouse"}, "actions": actions});
        let Some(key) = key else {
            return self.actions(json!([mouse(steps)]));
        };
        // Key and pointer advance tick by tick: the key goes down in the
        // first tick, the pointer waits for it, the key comes up last.
        let n = steps.len();
        let mut p = vec![json!({"type": "pause", "duration": 0})];
        p.extend(steps);
        p.push(json!({"type": "pause", "duration": 0}));
        let mut k = vec![json!({"type": "keyDown", "value": key})];
        k.extend((0..n).map(|_| json!({"type": "pause", "duration": 0})));
        k.push(json!({"type": "keyUp", "value": key}));
        self.actions(json!([{"type": "key", "id": "kbd", "actions": k}, mouse(p)]));
    }

    /// A PNG of the viewport.
    pub fn screenshot(&self) -> Vec<u8> {
        let v = self.cmd("GET", "/screenshot", None);
        let png = base64(v.as_str().expect("base64 PNG"));
        assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
        png
    }
}

/// Decodes standard base64 (the screenshot PNGs).
fn base64(text: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' => Some(62),
        b'/' => Some(63),
        _ => None,
    };
    let mut out = Vec::with_capacity(text.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for v in text.bytes().filter_map(val) {
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}
