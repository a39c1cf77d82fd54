//! The HTTP layer of `truscal label`: a blocking server on 127.0.0.1 that answers the page,
//! its script and style, the frames and the label API, and refuses everything else.
//!
//! Allowed: `GET /`, `/app.js`, `/app.css`, `/api/state`, `/frames/<path>` (a frame being
//! labelled, its path relative to the labelled folder), and `POST /api/label`, `/api/undo`
//! with a JSON body from the page's own origin. Refused:
//! - a `Host` other than `127.0.0.1:<port>` or `localhost:<port>` (a page of another site that
//!   renames itself to 127.0.0.1 by DNS): 403;
//! - a POST without the page's `Origin` (another site's form or script), or one a browser
//!   marks as cross-site (`Sec-Fetch-Site`): 403; with another body type than JSON: 415;
//! - frame paths with `..`, absolute paths, links out of the folder: 403; files that are not
//!   frames: 404;
//! - any other method: 405; any other path: 404.
//!
//! Every answer forbids framing, sniffing, referrers, other origins' use of the frames
//! (`Cross-Origin-Resource-Policy`) and, for the page, any script, style or connection not
//! its own (`Content-Security-Policy`).

use std::io::Read;

use truscal_pipeline::label::{LabelError, LabelStore, PathRefusal};

use super::api;

/// The page and its files, served from the binary (no network access needed).
const INDEX_HTML: &str = include_str!("page/index.html");
const APP_JS: &str = include_str!("page/app.js");
const APP_CSS: &str = include_str!("page/app.css");

/// The largest request body read, bytes (a label change is under 200).
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// The content security policy of every answer: nothing but the server's own script, style,
/// images and API.
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; \
                   connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

/// What the server was asked: the parts of a request it looks at.
#[derive(Debug, Clone, Default)]
pub struct Request<'a> {
    /// `GET`, `POST`, ...
    pub method: &'a str,
    /// The request target as sent (path and query, percent-encoded).
    pub url: &'a str,
    /// The `Host` header.
    pub host: Option<&'a str>,
    /// The `Origin` header.
    pub origin: Option<&'a str>,
    /// The `Sec-Fetch-Site` header (sent by browsers).
    pub fetch_site: Option<&'a str>,
    /// The `Content-Type` header.
    pub content_type: Option<&'a str>,
    /// The body (at most [`MAX_BODY_BYTES`] + 1 bytes read).
    pub body: &'a [u8],
}

/// An answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    /// HTTP status code.
    pub status: u16,
    /// Its `Content-Type`.
    pub content_type: &'static str,
    /// Its body.
    pub body: Vec<u8>,
}

impl Reply {
    fn ok(content_type: &'static str, body: impl Into<Vec<u8>>) -> Self {
        Self {
            status: 200,
            content_type,
            body: body.into(),
        }
    }

    fn json(value: &serde_json::Value) -> Self {
        Self::ok("application/json", value.to_string())
    }

    /// A refusal or error: `status` with `message` as plain text.
    fn refuse(status: u16, message: impl std::fmt::Display) -> Self {
        Self {
            status,
            content_type: "text/plain; charset=utf-8",
            body: format!("{message}\n").into_bytes(),
        }
    }
}

/// The label store behind the page, and the port the page is served on.
pub struct App {
    /// The frames and labels.
    pub store: LabelStore,
    /// The port the server listens on (127.0.0.1).
    pub port: u16,
}

/// `%XX` escapes of a URL path decoded; `None` for a bad escape, `%00` or text that is not
/// UTF-8.
pub fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = s.get(i + 1..i + 3)?;
            let v = u8::from_str_radix(hex, 16).ok()?;
            if v == 0 {
                return None;
            }
            out.push(v);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

impl App {
    /// The hosts the page may be reached by.
    fn host_ok(&self, host: Option<&str>) -> bool {
        let port = self.port;
        host.is_some_and(|h| h == format!("127.0.0.1:{port}") || h == format!("localhost:{port}"))
    }

    /// Answers one request (see the module docs for what is refused).
    pub fn route(&mut self, req: &Request<'_>) -> Reply {
        if !self.host_ok(req.host) {
            return Reply::refuse(
                403,
                format!("refused: Host {:?} is not this server", req.host.unwrap_or("")),
            );
        }
        let path = req.url.split(['?', '#']).next().unwrap_or("");
        match req.method {
            "GET" => self.get(path),
            "POST" => self.post(path, req),
            other => Reply::refuse(405, format!("refused: method {other} (only GET and POST)")),
        }
    }

    fn get(&self, path: &str) -> Reply {
        match path {
            "/" | "/index.html" => Reply::ok("text/html; charset=utf-8", INDEX_HTML),
            "/app.js" => Reply::ok("text/javascript; charset=utf-8", APP_JS),
            "/app.css" => Reply::ok("text/css; charset=utf-8", APP_CSS),
            "/api/state" => Reply::json(&api::state(&self.store)),
            _ => match path.strip_prefix("/frames/") {
                Some(rel) => self.frame(rel),
                None => Reply::refuse(404, format!("no such page: {path}")),
            },
        }
    }

    fn frame(&self, rel: &str) -> Reply {
        let Some(rel) = percent_decode(rel) else {
            return Reply::refuse(400, "refused: a bad %-escape in the path");
        };
        match self.store.frame_file(&rel) {
            Ok((_, path)) => match std::fs::read(&path) {
                Ok(bytes) => Reply::ok("image/png", bytes),
                Err(e) => Reply::refuse(404, format!("{}: cannot read: {e}", path.display())),
            },
            Err(e @ (PathRefusal::Missing { .. } | PathRefusal::NotAFrame { .. })) => Reply::refuse(404, e),
            Err(e) => Reply::refuse(403, format!("refused: {e}")),
        }
    }

    fn post(&mut self, path: &str, req: &Request<'_>) -> Reply {
        let own = format!("http://{}", req.host.unwrap_or(""));
        if req.origin != Some(own.as_str()) {
            return Reply::refuse(
                403,
                format!(
                    "refused: a POST from {:?}, not from this page ({own})",
                    req.origin.unwrap_or("no origin")
                ),
            );
        }
        if req.fetch_site.is_some_and(|s| s != "same-origin") {
            return Reply::refuse(403, "refused: a cross-site POST");
        }
        let json = req.content_type.is_some_and(|t| {
            t.split(';')
                .next()
                .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"))
        });
        if !json {
            return Reply::refuse(415, "refused: the body must be application/json");
        }
        if req.body.len() > MAX_BODY_BYTES {
            return Reply::refuse(413, format!("refused: a body over {MAX_BODY_BYTES} bytes"));
        }
        let result = match path {
            "/api/label" => match serde_json::from_slice::<api::Change>(req.body) {
                Ok(change) => api::apply(&mut self.store, &change),
                Err(e) => return Reply::refuse(400, format!("not a label change: {e}")),
            },
            "/api/undo" => self
                .store
                .undo()
                .map(|frame| frame.map(|f| api::change(&self.store, f))),
            _ => return Reply::refuse(404, format!("no such API: {path}")),
        };
        match result {
            Ok(Some(answer)) => Reply::json(&answer),
            Ok(None) => Reply::json(&api::nothing(&self.store)),
            Err(e @ LabelError::ChangedOnDisk { .. }) => Reply::refuse(409, e),
            Err(e @ LabelError::Save(_)) => Reply::refuse(500, e),
            Err(e) => Reply::refuse(400, e),
        }
    }
}

/// The headers `name` in `req`, first value.
fn header<'a>(req: &'a tiny_http::Request, name: &'static str) -> Option<&'a str> {
    req.headers()
        .iter()
        .find(|h| h.field.equiv(name))
        .map(|h| h.value.as_str())
}

/// Serves `app` on `http` until the process ends, one request at a time (every change is
/// saved before the next request is read).
pub fn serve(http: &tiny_http::Server, app: &mut App) {
    for mut rq in http.incoming_requests() {
        let method = rq.method().as_str().to_string();
        let mut body = Vec::new();
        if method == "POST" {
            let _ = rq
                .as_reader()
                .take(MAX_BODY_BYTES as u64 + 1)
                .read_to_end(&mut body);
        }
        let reply = {
            let req = Request {
                method: &method,
                url: rq.url(),
                host: header(&rq, "Host"),
                origin: header(&rq, "Origin"),
                fetch_site: header(&rq, "Sec-Fetch-Site"),
                content_type: header(&rq, "Content-Type"),
                body: &body,
            };
            app.route(&req)
        };
        let _ = rq.respond(response(reply));
    }
}

/// The tiny_http answer of `reply`, with the security headers of every answer.
fn response(reply: Reply) -> tiny_http::Response<std::io::Cursor<Vec<u8>>> {
    let mut r = tiny_http::Response::from_data(reply.body).with_status_code(reply.status);
    let headers = [
        ("Content-Type", reply.content_type),
        ("Content-Security-Policy", CSP),
        ("X-Content-Type-Options", "nosniff"),
        ("X-Frame-Options", "DENY"),
        ("Referrer-Policy", "no-referrer"),
        ("Cross-Origin-Resource-Policy", "same-origin"),
        ("Cache-Control", "no-store"),
    ];
    for (k, v) in headers {
        if let Ok(h) = tiny_http::Header::from_bytes(k.as_bytes(), v.as_bytes()) {
            r.add_header(h);
        }
    }
    if reply.status == 405 {
        if let Ok(h) = tiny_http::Header::from_bytes(&b"Allow"[..], &b"GET, POST"[..]) {
            r.add_header(h);
        }
    }
    r
}
