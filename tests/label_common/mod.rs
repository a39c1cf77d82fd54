//! Helpers of the `truscal label` tests: the server as a child process, raw HTTP requests,
//! and a headless Chromium driven over the DevTools protocol through a pipe (no WebDriver, no
//! port: `--remote-debugging-pipe` reads commands on fd 3 and writes answers on fd 4, each a
//! JSON message ended by a NUL byte).

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::{json, Value};

/// A copy of `fixtures/sim` (its frames and session.toml; its labels.csv only with `labels`)
/// in a new temporary folder: the folder and the copy's path.
pub fn sim_copy(labels: bool) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/sim");
    let dir = tmp.path().join("sim");
    for sub in ["S", "T"] {
        std::fs::create_dir_all(dir.join(sub)).expect("mkdir");
        for e in std::fs::read_dir(src.join(sub)).expect("fixtures") {
            let e = e.expect("entry");
            std::fs::copy(e.path(), dir.join(sub).join(e.file_name())).expect("copy");
        }
    }
    std::fs::copy(src.join("session.toml"), dir.join("session.toml")).expect("copy");
    if labels {
        std::fs::copy(src.join("labels.csv"), dir.join("labels.csv")).expect("copy");
    }
    (tmp, dir)
}

/// `truscal label` running on a folder; killed when dropped.
pub struct LabelServer {
    /// The child process.
    pub child: Child,
    /// The port it serves on (127.0.0.1).
    pub port: u16,
    /// What it printed before its address.
    pub stdout: String,
}

impl LabelServer {
    /// Starts `truscal label DIR ARGS...` and waits for its address (60 s at most).
    pub fn start(dir: &Path, args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_truscal"))
            .arg("label")
            .arg(dir)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("start truscal label");
        let out = child.stdout.take().expect("stdout");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut stdout = String::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let line = rx.recv_timeout(left).unwrap_or_else(|_| {
                let _ = child.kill();
                let _ = child.wait();
                panic!("truscal label printed no address; it printed:\n{stdout}")
            });
            if let Some(rest) = line.split("http://127.0.0.1:").nth(1) {
                let port = rest
                    .split('/')
                    .next()
                    .and_then(|p| p.parse().ok())
                    .expect("a port");
                return Self { child, port, stdout };
            }
            stdout.push_str(&line);
            stdout.push('\n');
        }
    }

    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://127.0.0.1:{}/", self.port)
    }

    /// Kills the server (SIGKILL) and waits for it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for LabelServer {
    fn drop(&mut self) {
        self.kill();
    }
}

/// An HTTP answer: status, headers (lower-case names) and body.
#[derive(Debug)]
pub struct Answer {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Answer {
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

/// Sends `head` (request line and headers, without the final blank line) and `body` to
/// 127.0.0.1:`port` as they are, with `Connection: close`, and reads the answer.
pub fn raw(port: u16, head: &str, body: &[u8]) -> Answer {
    try_raw(port, head, body).unwrap_or_else(|e| panic!("{head}: {e}"))
}

/// [`raw`], or why there was no answer (no server, a connection closed before the answer).
pub fn try_raw(port: u16, head: &str, body: &[u8]) -> Result<Answer, String> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).map_err(|e| format!("connect: {e}"))?;
    s.set_read_timeout(Some(Duration::from_secs(20)))
        .map_err(|e| e.to_string())?;
    let mut req = format!("{head}\r\nConnection: close\r\n");
    if !body.is_empty() {
        req.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).map_err(|e| format!("send: {e}"))?;
    s.write_all(body).map_err(|e| format!("send: {e}"))?;
    let mut bytes = Vec::new();
    s.read_to_end(&mut bytes).map_err(|e| format!("read: {e}"))?;
    let split = bytes
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or("no HTTP answer")?;
    let head = String::from_utf8_lossy(&bytes[..split]).into_owned();
    let mut lines = head.split("\r\n");
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|c| c.parse().ok())
        .ok_or("no status line")?;
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut body = bytes[split + 4..].to_vec();
    let chunked = headers
        .iter()
        .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"));
    if chunked {
        body = dechunk(&body);
    }
    Ok(Answer {
        status,
        headers,
        body,
    })
}

/// The body of a `Transfer-Encoding: chunked` answer (the server sends large bodies so).
fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n").expect("a chunk size");
        let size = std::str::from_utf8(&b[..eol]).expect("a chunk size");
        let size =
            usize::from_str_radix(size.split(';').next().unwrap_or("").trim(), 16).expect("a chunk size");
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&b[eol + 2..eol + 2 + size]);
        b = &b[eol + 2 + size + 2..];
    }
}

/// `GET path` as the page would (Host 127.0.0.1:port).
pub fn get(port: u16, path: &str) -> Answer {
    raw(
        port,
        &format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}"),
        b"",
    )
}

/// `POST path` of a JSON body with the page's own Origin.
pub fn post(port: u16, path: &str, body: &Value) -> Answer {
    try_post(port, path, body).unwrap_or_else(|e| panic!("POST {path}: {e}"))
}

/// [`post`], or why there was no answer.
pub fn try_post(port: u16, path: &str, body: &Value) -> Result<Answer, String> {
    let head = format!(
        "POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nOrigin: http://127.0.0.1:{port}\r\nContent-Type: application/json"
    );
    try_raw(port, &head, body.to_string().as_bytes())
}

/// The server's state (`GET /api/state`).
pub fn state(port: u16) -> Value {
    let a = get(port, "/api/state");
    assert_eq!(a.status, 200, "{}", a.text());
    serde_json::from_slice(&a.body).expect("state JSON")
}

/// The rows of a labels file as (image, plane, u, v) text, header checked.
pub fn rows(path: &Path) -> Vec<[String; 4]> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("image,plane,u,v"), "{text}");
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 4, "{l}");
            [f[0].into(), f[1].into(), f[2].into(), f[3].into()]
        })
        .collect()
}

/// Debian's Chromium, when installed.
pub fn chromium() -> Option<PathBuf> {
    let p = PathBuf::from("/usr/bin/chromium");
    p.exists().then_some(p)
}

/// A headless Chromium with one page, driven over the DevTools protocol.
pub struct Browser {
    child: Child,
    to: std::io::PipeWriter,
    from: mpsc::Receiver<Value>,
    next_id: u64,
    session: String,
    _profile: tempfile::TempDir,
}

/// How long one DevTools command may take.
const CALL_TIMEOUT: Duration = Duration::from_secs(30);

impl Browser {
    /// Starts Chromium (flags as on this kind of machine: no sandbox as root, no GPU, no
    /// background connections, a fresh profile) with a `width` x `height` page.
    pub fn launch(chromium: &Path, width: u32, height: u32) -> Self {
        use std::os::fd::AsRawFd;
        use std::os::unix::process::CommandExt;
        let profile = tempfile::tempdir().expect("profile");
        let (cmd_r, cmd_w) = std::io::pipe().expect("pipe");
        let (evt_r, evt_w) = std::io::pipe().expect("pipe");
        let (r_fd, w_fd) = (cmd_r.as_raw_fd(), evt_w.as_raw_fd());
        let mut cmd = Command::new(chromium);
        cmd.args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-extensions",
            "--remote-debugging-pipe",
            &format!("--window-size={width},{height}"),
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("about:blank")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null());
        // SAFETY: runs in the forked child before exec; fcntl and dup2 are async-signal-safe.
        // The pipe ends are first copied above fd 10 so that placing them on 3 and 4 cannot
        // overwrite one with the other.
        unsafe {
            cmd.pre_exec(move || {
                let a = libc::fcntl(r_fd, libc::F_DUPFD, 10);
                let b = libc::fcntl(w_fd, libc::F_DUPFD, 10);
                if a < 0 || b < 0 || libc::dup2(a, 3) < 0 || libc::dup2(b, 4) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd.spawn().expect("start chromium");
        drop(cmd_r);
        drop(evt_w);
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut r = BufReader::new(evt_r);
            let mut buf = Vec::new();
            while r.read_until(0, &mut buf).is_ok_and(|n| n > 0) {
                if buf.last() == Some(&0) {
                    buf.pop();
                }
                if let Ok(v) = serde_json::from_slice::<Value>(&buf) {
                    if tx.send(v).is_err() {
                        break;
                    }
                }
                buf.clear();
            }
        });
        let mut b = Self {
            child,
            to: cmd_w,
            from: rx,
            next_id: 0,
            session: String::new(),
            _profile: profile,
        };
        let target = b.send(None, "Target.createTarget", json!({"url": "about:blank"}));
        let id = target["targetId"].as_str().expect("a target").to_string();
        let att = b.send(
            None,
            "Target.attachToTarget",
            json!({"targetId": id, "flatten": true}),
        );
        b.session = att["sessionId"].as_str().expect("a session").to_string();
        b.call("Page.enable", json!({}));
        b.call("Runtime.enable", json!({}));
        b
    }

    /// Sends one command (to the page's session, or to the browser) and waits for its answer.
    fn send(&mut self, session: Option<&str>, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = session {
            msg["sessionId"] = json!(s);
        }
        let mut bytes = msg.to_string().into_bytes();
        bytes.push(0);
        self.to.write_all(&bytes).expect("send to chromium");
        let deadline = Instant::now() + CALL_TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let v = self
                .from
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("chromium did not answer {method}"));
            if v["id"].as_u64() == Some(id) {
                assert!(v.get("error").is_none(), "{method}: {}", v["error"]);
                return v["result"].clone();
            }
        }
    }

    /// A command to the page.
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        let s = self.session.clone();
        self.send(Some(&s), method, params)
    }

    /// The value of a JavaScript expression in the page (promises awaited).
    pub fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
        );
        assert!(
            r.get("exceptionDetails").is_none(),
            "{expr}: {}",
            r["exceptionDetails"]
        );
        r["result"]["value"].clone()
    }

    /// Waits until `expr` is true in the page (`timeout` at most).
    pub fn wait_for(&mut self, expr: &str, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.eval(&format!("!!({expr})")) == json!(true) {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!("timed out waiting for {expr}");
    }

    /// Opens `url`.
    pub fn navigate(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url}));
    }

    /// One mouse event at page point (x, y), CSS pixels.
    pub fn mouse(&mut self, kind: &str, x: f64, y: f64, buttons: u32) {
        let mut p = json!({"type": kind, "x": x, "y": y, "buttons": buttons});
        if kind == "mousePressed" || kind == "mouseReleased" {
            p["button"] = json!("left");
            p["clickCount"] = json!(1);
        }
        self.call("Input.dispatchMouseEvent", p);
    }

    /// A left click at (x, y): move there, press, release.
    pub fn click(&mut self, x: f64, y: f64) {
        self.mouse("mouseMoved", x, y, 0);
        self.mouse("mousePressed", x, y, 1);
        self.mouse("mouseReleased", x, y, 0);
    }

    /// A drag with the left button from (x0, y0) to (x1, y1).
    pub fn drag(&mut self, from: (f64, f64), to: (f64, f64)) {
        self.mouse("mouseMoved", from.0, from.1, 0);
        self.mouse("mousePressed", from.0, from.1, 1);
        for k in 1..=5 {
            let t = f64::from(k) / 5.0;
            self.mouse(
                "mouseMoved",
                from.0 + t * (to.0 - from.0),
                from.1 + t * (to.1 - from.1),
                1,
            );
        }
        self.mouse("mouseReleased", to.0, to.1, 0);
    }

    /// A wheel turn at (x, y) (`delta_y` < 0 zooms in).
    pub fn wheel(&mut self, x: f64, y: f64, delta_y: f64) {
        self.call(
            "Input.dispatchMouseEvent",
            json!({"type": "mouseWheel", "x": x, "y": y, "deltaX": 0, "deltaY": delta_y}),
        );
    }

    /// One keystroke of a printable key (`"a"`, `"x"`, `"z"`, `" "`).
    pub fn key(&mut self, key: &str) {
        let c = key.chars().next().expect("a key");
        let (code, vk) = if c == ' ' {
            ("Space".to_string(), 32)
        } else if c.is_ascii_digit() {
            (format!("Digit{c}"), c as u32)
        } else {
            (
                format!("Key{}", c.to_ascii_uppercase()),
                c.to_ascii_uppercase() as u32,
            )
        };
        let base = json!({"key": key, "code": code, "windowsVirtualKeyCode": vk});
        let mut down = base.clone();
        down["type"] = json!("keyDown");
        down["text"] = json!(key);
        self.call("Input.dispatchKeyEvent", down);
        let mut up = base;
        up["type"] = json!("keyUp");
        self.call("Input.dispatchKeyEvent", up);
    }

    /// The page point nearest image pixel (u, v) of the frame shown, in whole CSS pixels as
    /// a mouse gives them (Chromium drops the fraction of a dispatched mouse position): it
    /// lies within half a CSS pixel of (u, v) on the screen, `0.5 / scale` image pixels.
    pub fn screen_of(&mut self, u: f64, v: f64) -> (f64, f64) {
        let p = self.eval(&format!("truscal.toScreen({u}, {v})"));
        (
            p[0].as_f64().expect("x").round(),
            p[1].as_f64().expect("y").round(),
        )
    }

    /// Waits until the page has drawn its frame and every change is answered.
    pub fn settle(&mut self) {
        self.wait_for("window.truscal && truscal.ready", Duration::from_secs(20));
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
