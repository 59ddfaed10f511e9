//! Integration test: the OctoPrint plugin (plugin/octoprint) in a real
//! OctoPrint. The server runs on 127.0.0.1 with a throwaway base folder, a
//! pre-written config and a known API key; G-code from four slicers goes in
//! through the REST API, and what OctoPrint stored must pass the regrade
//! invariant checker and equal a local `varilayer regrade`. A file varilayer
//! refuses must be stored byte for byte, with the reason in octoprint.log.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{bin, tempdir, testdata, INCH_GCODE};
use crate::webdriver::{free_port, http, Browser, Reply};

/// OctoPrint's executable: `VARILAYER_OCTOPRINT`, else the venv `.ci/run`
/// makes in `target/venv-octoprint`. Skips (None) when absent, panics under
/// `VARILAYER_REQUIRE_SLICERS=1`.
fn octoprint() -> Option<PathBuf> {
    let p = std::env::var_os("VARILAYER_OCTOPRINT")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("target/venv-octoprint/bin/octoprint")
        });
    if p.is_file() {
        return Some(p);
    }
    if std::env::var("VARILAYER_REQUIRE_SLICERS").as_deref() == Ok("1") {
        panic!(
            "OctoPrint is required (VARILAYER_REQUIRE_SLICERS=1) but {} is absent",
            p.display()
        );
    }
    eprintln!(
        "skipping: OctoPrint is not installed at {} (see .ci/run)",
        p.display()
    );
    None
}

/// Installs the plugin into OctoPrint's venv unless the installed copy is
/// the one in this tree.
fn install_plugin(venv_bin: &Path) {
    // The tests run in parallel; one pip at a time.
    static PIP: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = PIP.lock().unwrap_or_else(|e| e.into_inner());
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("plugin/octoprint");
    let found = Command::new(venv_bin.join("python"))
        .args([
            "-c",
            "import os, octoprint_varilayer as m; print(os.path.dirname(m.__file__))",
        ])
        .output()
        .unwrap();
    let installed = PathBuf::from(String::from_utf8_lossy(&found.stdout).trim());
    let files = [
        "__init__.py",
        "templates/varilayer_settings.jinja2",
        "static/js/varilayer.js",
    ];
    let current = found.status.success()
        && files.iter().all(|f| {
            std::fs::read(installed.join(f)).ok()
                == std::fs::read(src.join("octoprint_varilayer").join(f)).ok()
        });
    if current {
        return;
    }
    let o = Command::new(venv_bin.join("pip"))
        .args([
            "install",
            "--quiet",
            "--no-build-isolation",
            "--no-deps",
            "--force-reinstall",
        ])
        .arg(&src)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "pip install the plugin: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The running server; dropping it stops it (SIGTERM, then SIGKILL).
struct Server {
    child: Child,
    port: u16,
    key: String,
    password: String,
    basedir: PathBuf,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let until = Instant::now() + Duration::from_secs(10);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn random_hex(n: usize) -> String {
    let mut b = vec![0u8; n];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .expect("read /dev/urandom");
    b.iter().map(|x| format!("{x:02x}")).collect()
}

impl Server {
    fn start(octoprint: &Path, basedir: &Path) -> Server {
        let bindir = octoprint.parent().unwrap();
        install_plugin(bindir);
        let config = format!(
            "server:
  firstRun: false
  onlineCheck: {{enabled: false}}
  pluginBlacklist: {{enabled: false}}
  pythonEolCheck: {{enabled: false}}
gcodeAnalysis: {{runAt: never}}
plugins:
  _disabled: [announcements, discovery, errortracking, health_check, pluginmanager, softwareupdate, tracking]
  tracking: {{enabled: false}}
  varilayer:
    binary: {}
    z_step: 0.04
",
            env!("CARGO_BIN_EXE_varilayer")
        );
        std::fs::write(basedir.join("config.yaml"), config).unwrap();
        let password = random_hex(12);
        let o = Command::new(octoprint)
            .arg("--basedir")
            .arg(basedir)
            .args(["user", "add", "tester", "--password", &password, "--admin"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let key = random_hex(16);
        let keys = basedir.join("data/appkeys");
        std::fs::create_dir_all(&keys).unwrap();
        std::fs::write(
            keys.join("keys.yaml"),
            format!("tester:\n- app_id: tests\n  api_key: {key}\n"),
        )
        .unwrap();
        let port = free_port();
        let log = std::fs::File::create(basedir.join("serve.out")).unwrap();
        let child = Command::new(octoprint)
            .arg("--basedir")
            .arg(basedir)
            .args(["serve", "--host", "127.0.0.1", "--port", &port.to_string()])
            .arg("--iknowwhatimdoing")
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        let mut s = Server {
            child,
            port,
            key,
            password,
            basedir: basedir.to_path_buf(),
        };
        let until = Instant::now() + Duration::from_secs(90);
        loop {
            if let Ok(Some(status)) = s.child.try_wait() {
                panic!("OctoPrint exited ({status}): {}", s.output());
            }
            if let Ok(r) = s.request("GET", "/api/version", &[], b"") {
                if r.status == 200 {
                    return s;
                }
            }
            assert!(
                Instant::now() < until,
                "OctoPrint did not answer: {}",
                s.output()
            );
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    fn output(&self) -> String {
        std::fs::read_to_string(self.basedir.join("serve.out")).unwrap_or_default()
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.basedir.join("logs/octoprint.log")).unwrap_or_default()
    }

    /// One HTTP/1.1 request with the API key.
    fn request(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: &[u8],
    ) -> std::io::Result<Reply> {
        let mut with_key = vec![("X-Api-Key", self.key.as_str())];
        with_key.extend_from_slice(headers);
        http(self.port, method, path, &with_key, body)
    }

    /// Uploads a file as the web UI and slicers do (multipart field `file`).
    fn upload(&self, name: &str, bytes: &[u8]) -> Reply {
        let boundary = format!("----varilayer{}", random_hex(8));
        let mut body = format!(
            "--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"{name}\"\r\nContent-Type: application/octet-stream\r\n\r\n"
        )
        .into_bytes();
        body.extend_from_slice(bytes);
        body.extend_from_slice(format!("\r\n--{boundary}--\r\n").as_bytes());
        let ct = format!("multipart/form-data; boundary={boundary}");
        self.request(
            "POST",
            "/api/files/local",
            &[("Content-Type", ct.as_str())],
            &body,
        )
        .expect("upload")
    }

    /// What OctoPrint stored under `name`.
    fn download(&self, name: &str) -> Vec<u8> {
        let r = self
            .request("GET", &format!("/downloads/files/local/{name}"), &[], b"")
            .expect("download");
        assert_eq!(r.status, 200, "download {name}");
        r.body
    }

    fn json(&self, method: &str, path: &str, body: &serde_json::Value) -> serde_json::Value {
        let r = self
            .request(
                method,
                path,
                &[("Content-Type", "application/json")],
                body.to_string().as_bytes(),
            )
            .unwrap();
        assert!(r.status < 300, "{method} {path}: {}", r.status);
        serde_json::from_slice(&r.body).unwrap_or(serde_json::Value::Null)
    }
}

/// A web UI's push channel: OctoPrint's raw WebSocket at /sockjs/websocket,
/// logged in with the user's session, the way the UI receives plugin messages.
struct Socket {
    stream: TcpStream,
    buf: Vec<u8>,
}

impl Socket {
    fn open(server: &Server) -> Socket {
        let login = server.json("POST", "/api/login", &serde_json::json!({"passive": true}));
        let auth = format!(
            "{}:{}",
            login["name"].as_str().expect("login name"),
            login["session"].as_str().expect("login session")
        );
        let mut stream = TcpStream::connect(("127.0.0.1", server.port)).unwrap();
        write!(
            stream,
            "GET /sockjs/websocket HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dmFyaWxheWVyIHRlc3RzIQ==\r\nSec-WebSocket-Version: 13\r\n\r\n",
            server.port
        )
        .unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let mut sock = Socket {
            stream,
            buf: Vec::new(),
        };
        let until = Instant::now() + Duration::from_secs(10);
        let end = loop {
            if let Some(i) = sock.buf.windows(4).position(|w| w == b"\r\n\r\n") {
                break i;
            }
            assert!(sock.fill(until), "no WebSocket handshake");
        };
        let head = String::from_utf8_lossy(&sock.buf[..end]).into_owned();
        assert!(head.starts_with("HTTP/1.1 101"), "{head}");
        sock.buf.drain(..end + 4);
        sock.send(&serde_json::json!({ "auth": auth }).to_string());
        sock
    }

    /// Reads more bytes; false once `until` has passed.
    fn fill(&mut self, until: Instant) -> bool {
        let mut chunk = [0u8; 65536];
        while Instant::now() < until {
            match self.stream.read(&mut chunk) {
                Ok(0) => return false,
                Ok(n) => {
                    self.buf.extend_from_slice(&chunk[..n]);
                    return true;
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => return false,
            }
        }
        false
    }

    /// A client text frame (masked, as RFC 6455 requires of clients).
    fn send(&mut self, text: &str) {
        let p = text.as_bytes();
        let mut f = vec![0x81u8];
        if p.len() < 126 {
            f.push(0x80 | p.len() as u8);
        } else {
            f.push(0x80 | 126);
            f.extend_from_slice(&(p.len() as u16).to_be_bytes());
        }
        let mask = [0x5a, 0x17, 0xc3, 0x08];
        f.extend_from_slice(&mask);
        f.extend(p.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
        self.stream.write_all(&f).unwrap();
    }

    /// The next whole text message, or None by `until`.
    fn next(&mut self, until: Instant) -> Option<String> {
        let mut message = Vec::new();
        loop {
            let b = &self.buf;
            let frame = (b.len() >= 2).then(|| {
                let (fin, op, short) = (b[0] & 0x80 != 0, b[0] & 0x0f, (b[1] & 0x7f) as usize);
                let (len, at) = match short {
                    126 if b.len() >= 4 => (u16::from_be_bytes([b[2], b[3]]) as usize, 4),
                    127 if b.len() >= 10 => (
                        u64::from_be_bytes(b[2..10].try_into().unwrap()) as usize,
                        10,
                    ),
                    126 | 127 => (usize::MAX, 0),
                    n => (n, 2),
                };
                (fin, op, len, at)
            });
            match frame {
                Some((fin, op, len, at)) if len != usize::MAX && self.buf.len() >= at + len => {
                    let payload: Vec<u8> = self.buf.drain(..at + len).skip(at).collect();
                    match op {
                        0 | 1 => {
                            message.extend_from_slice(&payload);
                            if fin {
                                return Some(String::from_utf8_lossy(&message).into_owned());
                            }
                        }
                        8 => return None,
                        _ => {} // ping, pong: nothing to answer within a test
                    }
                }
                _ => {
                    if !self.fill(until) {
                        return None;
                    }
                }
            }
        }
    }
}

/// `varilayer regrade ARGS` on a copy of `bytes`, as a user would run it.
fn regrade_locally(dir: &Path, name: &str, bytes: &[u8], args: &[&str]) -> Vec<u8> {
    let (input, out) = (dir.join(name), dir.join(format!("local-{name}")));
    std::fs::write(&input, bytes).unwrap();
    let o = bin()
        .arg("regrade")
        .args(args)
        .arg(&input)
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read(out).unwrap()
}

/// Waits for `needle` in octoprint.log (the logger writes as it goes).
fn wait_for_log(server: &Server, needle: &str) -> String {
    wait_for_log_within(server, needle, 10)
}

fn wait_for_log_within(server: &Server, needle: &str, secs: u64) -> String {
    let until = Instant::now() + Duration::from_secs(secs);
    loop {
        let log = server.log();
        if log.contains(needle) || Instant::now() > until {
            return log;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn uploads_from_four_slicers_are_regraded_and_a_bad_one_is_stored_unchanged() {
    let Some(op) = octoprint() else { return };
    let files = [
        "gcode/duet_PrusaSlicer.gcode",
        "gcode/bambustudio_25_reference_plate_1.gcode",
        "gcode/duet_Cura.gcode",
        "gcode/duet_Slic3r.gcode",
    ];
    let inputs: Vec<PathBuf> = files.iter().filter_map(|f| testdata(f)).collect();
    if inputs.len() < files.len() {
        return;
    }
    let (base, scratch) = (tempdir(), tempdir());
    let server = Server::start(&op, base.path());

    // The settings dialog's values, the template and the notification script
    // are served.
    let settings = server.json("GET", "/api/settings", &serde_json::Value::Null);
    let ours = &settings["plugins"]["varilayer"];
    assert_eq!(ours["z_step"], 0.04, "{ours}");
    assert_eq!(ours["enabled"], true, "{ours}");
    assert_eq!(ours["binary"], env!("CARGO_BIN_EXE_varilayer"), "{ours}");
    let index = server.request("GET", "/", &[], b"").unwrap();
    assert!(
        String::from_utf8_lossy(&index.body).contains("settings_plugin_varilayer"),
        "the settings dialog has no Varilayer page"
    );
    let js = server
        .request("GET", "/plugin/varilayer/static/js/varilayer.js", &[], b"")
        .unwrap();
    assert_eq!(js.status, 200);
    assert!(String::from_utf8_lossy(&js.body).contains("PNotify"));

    for p in &inputs {
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        let old = std::fs::read(p).unwrap();
        let r = server.upload(&name, &old);
        assert_eq!(
            r.status,
            201,
            "{name}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let stored = server.download(&name);
        assert!(stored != old, "{name}: stored as uploaded");
        let local = regrade_locally(scratch.path(), &name, &old, &["--z-step", "0.04"]);
        assert!(
            stored == local,
            "{name}: OctoPrint's copy differs from a local regrade"
        );
        let (o, n) = (
            String::from_utf8_lossy(&old),
            String::from_utf8_lossy(&stored),
        );
        let checked = crate::gcode::check(&o, &n, 0.04, 0.0, crate::gcode::is_vase(&name, &o));
        assert!(checked.extruding > 0, "{name}: nothing checked");
        let log = wait_for_log(&server, &format!("{name}: regraded"));
        assert!(
            log.contains(&format!("{name}: regraded")),
            "{name}: no log line"
        );
    }

    // A file dropped into OctoPrint's watched folder (a network share, say)
    // goes through the same hook.
    let old = std::fs::read(&inputs[2]).unwrap();
    let watched = base.path().join("watched");
    std::fs::write(watched.join(".dropped.part"), &old).unwrap();
    std::fs::rename(watched.join(".dropped.part"), watched.join("dropped.gcode")).unwrap();
    let until = Instant::now() + Duration::from_secs(60);
    while server
        .request("GET", "/api/files/local/dropped.gcode", &[], b"")
        .unwrap()
        .status
        != 200
    {
        assert!(
            Instant::now() < until,
            "the watched folder's file never arrived"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
    let local = regrade_locally(scratch.path(), "dropped.gcode", &old, &["--z-step", "0.04"]);
    assert!(
        server.download("dropped.gcode") == local,
        "watched file not regraded as locally"
    );
    let left: Vec<_> = std::fs::read_dir(&watched)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(left.is_empty(), "left in the watched folder: {left:?}");

    // Inch G-code: varilayer refuses it; OctoPrint stores it unchanged, logs
    // why and tells the web UI.
    let mut socket = Socket::open(&server);
    wait_for_log(&server, "User tester logged in on the socket");
    let bad = INCH_GCODE;
    let r = server.upload("inches.gcode", bad);
    assert_eq!(r.status, 201);
    assert_eq!(server.download("inches.gcode"), bad, "bad file changed");
    let log = wait_for_log(&server, "could not regrade inches.gcode");
    let line = log
        .lines()
        .find(|l| l.contains("could not regrade inches.gcode"))
        .unwrap_or_else(|| panic!("no failure line in octoprint.log:\n{log}"));
    assert!(line.contains("ERROR") && line.contains("G20"), "{line}");
    let until = Instant::now() + Duration::from_secs(10);
    let note = std::iter::from_fn(|| socket.next(until))
        .filter_map(|m| serde_json::from_str::<serde_json::Value>(&m).ok())
        .find(|m| m["plugin"]["plugin"] == "varilayer")
        .expect("no plugin message reached the web UI's socket");
    let data = &note["plugin"]["data"];
    assert_eq!(data["type"], "regrade_failed", "{note}");
    assert_eq!(data["file"], "inches.gcode", "{note}");
    assert!(data["reason"].as_str().unwrap().contains("G20"), "{note}");

    // Binary G-code never reaches the plugin: OctoPrint 1.11 refuses it.
    if let Some(bg) = testdata("gcode/libbgcode_mini_cube_ps2.8.1.bgcode") {
        let r = server.upload("cube.bgcode", &std::fs::read(bg).unwrap());
        assert_eq!(r.status, 415, "OctoPrint 1.11 refuses .bgcode uploads");
    }

    // Settings saved through the API take effect: a missing binary, steps
    // per mm, then off.
    let prusa = std::fs::read(&inputs[0]).unwrap();
    server.json(
        "POST",
        "/api/settings",
        &serde_json::json!({"plugins": {"varilayer": {"binary": "/nonexistent/varilayer"}}}),
    );
    server.upload("nobinary.gcode", &prusa);
    assert!(
        server.download("nobinary.gcode") == prusa,
        "no binary, yet changed"
    );
    let log = wait_for_log(&server, "could not regrade nobinary.gcode");
    assert!(log.contains("could not regrade nobinary.gcode, stored it unchanged: cannot run /nonexistent/varilayer"), "{log}");
    server.json(
        "POST",
        "/api/settings",
        &serde_json::json!({"plugins": {"varilayer": {"binary": env!("CARGO_BIN_EXE_varilayer")}}}),
    );
    server.json(
        "POST",
        "/api/settings",
        &serde_json::json!({"plugins": {"varilayer": {"z_steps_per_mm": 50, "extra_args": "--z-offset 0.01"}}}),
    );
    server.upload("fifty.gcode", &prusa);
    let local = regrade_locally(
        scratch.path(),
        "fifty.gcode",
        &prusa,
        &["--z-step", "0.02", "--z-offset", "0.01"],
    );
    assert!(
        server.download("fifty.gcode") == local,
        "z_steps_per_mm 50 is a 0.02 mm step, and the extra arguments are passed"
    );
    server.json(
        "POST",
        "/api/settings",
        &serde_json::json!({"plugins": {"varilayer": {"enabled": false}}}),
    );
    server.upload("off.gcode", &prusa);
    assert!(
        server.download("off.gcode") == prusa,
        "disabled, yet changed"
    );
    drop(server);
}

/// An input's current value (the DOM property, as the user sees it).
fn value(browser: &Browser, element: &str) -> String {
    browser
        .property(element, "value")
        .as_str()
        .unwrap_or_default()
        .to_string()
}

#[test]
fn the_web_ui_settings_dialog_and_the_notification_when_an_upload_is_not_regraded() {
    let Some(op) = octoprint() else { return };
    let Some(browser) = Browser::start() else {
        return;
    };
    let base = tempdir();
    let server = Server::start(&op, base.path());
    browser.goto(&format!("http://127.0.0.1:{}/", server.port));
    // The login form, typed into as a user would.
    let user = browser.wait_for("#login-user", 60);
    browser.type_into(&user, "tester");
    browser.type_into(&browser.wait_for("#login-password", 5), &server.password);
    browser.click(&browser.wait_for("#login-button", 5));
    // The UI is up once its socket has logged in.
    let log = wait_for_log_within(&server, "User tester logged in on the socket", 90);
    assert!(
        log.contains("User tester logged in on the socket"),
        "the web UI did not connect:\n{}",
        server.log()
    );
    // The settings dialog: the plugin's page shows the configured values,
    // and a Z step typed there and saved is the one uploads get.
    browser.click(&browser.wait_for("#navbar_show_settings", 30));
    browser.click(&browser.wait_for("#settings_plugin_varilayer_link a", 30));
    let field = |name: &str| {
        browser.wait_for(
            &format!("#settings_plugin_varilayer input[data-bind*='varilayer.{name}']"),
            10,
        )
    };
    let z = field("z_step");
    let until = Instant::now() + Duration::from_secs(20);
    while value(&browser, &z) != "0.04" {
        assert!(
            Instant::now() < until,
            "Z step shows {:?}",
            value(&browser, &z)
        );
        std::thread::sleep(Duration::from_millis(250));
    }
    assert_eq!(
        value(&browser, &field("binary")),
        env!("CARGO_BIN_EXE_varilayer")
    );
    browser.clear(&z);
    browser.type_into(&z, "0.02");
    browser.click(&browser.wait_for("[data-test-id='settings-save']", 5));
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let v = server.json("GET", "/api/settings", &serde_json::Value::Null);
        let step = &v["plugins"]["varilayer"]["z_step"];
        let step = step
            .as_f64()
            .or_else(|| step.as_str().and_then(|s| s.parse().ok()));
        if step == Some(0.02) {
            break;
        }
        assert!(
            Instant::now() < until,
            "the dialog did not save the Z step: {step:?}"
        );
        std::thread::sleep(Duration::from_millis(250));
    }
    if let Some(p) = testdata("gcode/duet_Slic3r.gcode") {
        let old = std::fs::read(p).unwrap();
        assert_eq!(server.upload("fine.gcode", &old).status, 201);
        let scratch = tempdir();
        let local = regrade_locally(scratch.path(), "fine.gcode", &old, &["--z-step", "0.02"]);
        assert!(
            server.download("fine.gcode") == local,
            "the dialog's Z step was not used"
        );
    }

    let bad = INCH_GCODE;
    assert_eq!(server.upload("inches.gcode", bad).status, 201);
    let until = Instant::now() + Duration::from_secs(30);
    let shown = loop {
        let texts: Vec<String> = browser
            .find_all(".ui-pnotify")
            .iter()
            .map(|e| browser.text(e))
            .collect();
        if let Some(t) = texts
            .iter()
            .find(|t| t.contains("inches.gcode not regraded"))
        {
            break t.clone();
        }
        assert!(
            Instant::now() < until,
            "no Varilayer notification; notifications shown: {texts:?}"
        );
        std::thread::sleep(Duration::from_millis(250));
    };
    assert!(
        shown.contains("Stored unchanged") && shown.contains("G20"),
        "{shown}"
    );
    assert_eq!(server.download("inches.gcode"), bad);
    drop(browser);
    drop(server);
}
