//! The opening handshake of RFC 6455 §4.2 as a pure function of the request's bytes: the
//! request parsed (at most [`MAX_REQUEST_BYTES`], `httparse`), checked (a GET with
//! `Upgrade: websocket`, `Connection: upgrade`, version 13, a 16-byte key), a Foxglove
//! subprotocol chosen, the `Origin` checked, and the response's bytes: 101, or an error status
//! with a line of text saying what to do.
//!
//! The Origin check keeps web pages from reading the stream: a browser sends the page's origin
//! and a native client (PlotJuggler, the desktop apps, scripts) sends none. Allowed: no Origin,
//! `https://app.foxglove.dev`, pages served from this machine (`http(s)://localhost`,
//! `127.0.0.1`, `[::1]`, any port) and the origins configured in `monitor.foxglove_origins`.

/// A request head longer than this is refused (431).
pub const MAX_REQUEST_BYTES: usize = 8192;
/// Headers beyond this many are refused (431).
const MAX_HEADERS: usize = 32;

/// The subprotocols the server speaks, in order of preference (foxglove/ws-protocol; the SDK's
/// name first, the older name that PlotJuggler and older apps offer second).
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// The origins a browser page may connect from besides the local ones.
pub const DEFAULT_ORIGINS: [&str; 1] = ["https://app.foxglove.dev"];

/// Which `Origin` headers are accepted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OriginPolicy {
    /// Exact origins (scheme, host and port as a browser writes them, lower case) allowed
    /// besides the local ones.
    pub allowed: Vec<String>,
}

impl Default for OriginPolicy {
    fn default() -> Self {
        Self::with_extra(&[])
    }
}

impl OriginPolicy {
    /// The default origins and `extra`.
    pub fn with_extra(extra: &[String]) -> Self {
        let mut allowed: Vec<String> = DEFAULT_ORIGINS.iter().map(|s| (*s).to_owned()).collect();
        allowed.extend(extra.iter().map(|o| o.trim().to_ascii_lowercase()));
        Self { allowed }
    }

    /// True if a request with this `Origin` (None: no header) may connect.
    pub fn allows(&self, origin: Option<&str>) -> bool {
        let Some(origin) = origin else {
            return true;
        };
        let origin = origin.trim().to_ascii_lowercase();
        if self.allowed.contains(&origin) {
            return true;
        }
        let Some(rest) = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
        else {
            return false;
        };
        // host[:port], the host a bracketed IPv6 address or a name.
        let (host, port) = match rest.strip_prefix('[') {
            Some(v6) => match v6.split_once(']') {
                Some((inner, after)) => (&rest[..inner.len() + 2], after),
                None => return false,
            },
            None => rest.find(':').map_or((rest, ""), |i| (&rest[..i], &rest[i..])),
        };
        let port_ok = port.is_empty()
            || port
                .strip_prefix(':')
                .is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
        port_ok && matches!(host, "localhost" | "127.0.0.1" | "[::1]")
    }
}

/// A handshake refused: the status and a line saying why and what to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Refusal {
    /// 400, 403, 405, 431 or 503.
    pub status: u16,
    /// The response body.
    pub reason: String,
}

impl Refusal {
    fn new(status: u16, reason: impl Into<String>) -> Self {
        Self {
            status,
            reason: reason.into(),
        }
    }

    /// The server is full (a client or handshake cap).
    pub fn busy(what: &str) -> Self {
        Self::new(503, format!("the Foxglove server is full ({what}); try again later"))
    }
}

/// An accepted handshake.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Accepted {
    /// The subprotocol chosen.
    pub subprotocol: &'static str,
    /// The response's `Sec-WebSocket-Accept` (§4.2.2).
    pub accept_key: String,
    /// Bytes of the request head (what follows is the client's first frames).
    pub head_len: usize,
    /// The control token of the URL's query (`?token=…`), if it gave one.
    pub token: Option<super::control::Secret>,
}

/// What the bytes received so far say.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Handshake {
    /// The request head is not complete yet.
    Incomplete,
    /// A WebSocket request the server accepts.
    Accept(Accepted),
    /// A request refused.
    Refuse(Refusal),
}

/// Decides on the request head in `bytes` (all bytes received on the connection so far).
pub fn decide(bytes: &[u8], origins: &OriginPolicy) -> Handshake {
    let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
    let mut request = httparse::Request::new(&mut headers);
    let head_len = match request.parse(bytes) {
        Ok(httparse::Status::Complete(n)) => n,
        Ok(httparse::Status::Partial) if bytes.len() >= MAX_REQUEST_BYTES => {
            return Handshake::Refuse(Refusal::new(
                431,
                format!("request head over {MAX_REQUEST_BYTES} bytes"),
            ));
        }
        Ok(httparse::Status::Partial) => return Handshake::Incomplete,
        Err(httparse::Error::TooManyHeaders) => {
            return Handshake::Refuse(Refusal::new(431, format!("more than {MAX_HEADERS} headers")));
        }
        Err(e) => return Handshake::Refuse(Refusal::new(400, format!("not an HTTP/1.1 request: {e}"))),
    };
    if head_len > MAX_REQUEST_BYTES {
        return Handshake::Refuse(Refusal::new(
            431,
            format!("request head over {MAX_REQUEST_BYTES} bytes"),
        ));
    }
    match check(&request, origins) {
        Ok((subprotocol, key)) => Handshake::Accept(Accepted {
            subprotocol,
            accept_key: tungstenite::handshake::derive_accept_key(key.as_bytes()),
            head_len,
            token: request.path.and_then(super::control::token_in_target),
        }),
        Err(refusal) => Handshake::Refuse(refusal),
    }
}

/// The values of header `name`, each comma-separated token trimmed.
fn tokens<'a>(request: &'a httparse::Request<'_, '_>, name: &'a str) -> impl Iterator<Item = &'a str> + 'a {
    request
        .headers
        .iter()
        .filter(move |h| h.name.eq_ignore_ascii_case(name))
        .filter_map(|h| std::str::from_utf8(h.value).ok())
        .flat_map(|v| v.split(','))
        .map(str::trim)
}

/// The one value of header `name`; a header given twice is refused.
fn single<'a>(request: &'a httparse::Request<'_, '_>, name: &str) -> Result<Option<&'a str>, Refusal> {
    let mut values = request.headers.iter().filter(|h| h.name.eq_ignore_ascii_case(name));
    let Some(first) = values.next() else {
        return Ok(None);
    };
    if values.next().is_some() {
        return Err(Refusal::new(400, format!("the header {name} is given twice")));
    }
    std::str::from_utf8(first.value)
        .map(|v| Some(v.trim()))
        .map_err(|_| Refusal::new(400, format!("the header {name} is not text")))
}

fn check<'a>(
    request: &'a httparse::Request<'_, '_>,
    origins: &OriginPolicy,
) -> Result<(&'static str, &'a str), Refusal> {
    if request.version != Some(1) {
        return Err(Refusal::new(400, "a WebSocket handshake is an HTTP/1.1 request"));
    }
    let upgrade = tokens(request, "upgrade").any(|t| t.eq_ignore_ascii_case("websocket"));
    let connection = tokens(request, "connection").any(|t| t.eq_ignore_ascii_case("upgrade"));
    if !upgrade || !connection {
        return Err(Refusal::new(
            400,
            format!(
                "this is the twip-rig monitor's Foxglove WebSocket server: open ws://<host>:<port> in Foxglove \
                 (Open connection, Foxglove WebSocket), offering the subprotocol {}",
                SUBPROTOCOLS[0]
            ),
        ));
    }
    if request.method != Some("GET") {
        return Err(Refusal::new(405, "a WebSocket handshake is a GET request"));
    }
    if single(request, "sec-websocket-version")? != Some("13") {
        return Err(Refusal::new(400, "Sec-WebSocket-Version must be 13"));
    }
    let key = single(request, "sec-websocket-key")?.unwrap_or("");
    let base64 = |b: u8| b.is_ascii_alphanumeric() || b == b'+' || b == b'/';
    let valid_key = key.len() == 24 && key.as_bytes()[..22].iter().all(|&b| base64(b)) && key.ends_with("==");
    if !valid_key {
        return Err(Refusal::new(
            400,
            "Sec-WebSocket-Key must be 16 bytes in base64 (RFC 6455 §4.1)",
        ));
    }
    let origin = single(request, "origin")?;
    if !origins.allows(origin) {
        return Err(Refusal::new(
            403,
            format!(
                "Origin {:?} may not read the live stream (allowed: none, local pages, {}; add yours to \
                 monitor.foxglove_origins)",
                origin.unwrap_or(""),
                origins.allowed.join(", ")
            ),
        ));
    }
    let offered: Vec<&str> = tokens(request, "sec-websocket-protocol").collect();
    match SUBPROTOCOLS.iter().find(|p| offered.contains(p)) {
        Some(p) => Ok((p, key)),
        None => Err(Refusal::new(
            400,
            format!("offer one of the subprotocols {SUBPROTOCOLS:?} (Sec-WebSocket-Protocol)"),
        )),
    }
}

/// The 101 response of an accepted handshake.
pub fn switching(accepted: &Accepted) -> Vec<u8> {
    format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Accept: {}\r\nSec-WebSocket-Protocol: {}\r\n\r\n",
        accepted.accept_key, accepted.subprotocol
    )
    .into_bytes()
}

/// The response of a refused handshake; the connection closes after it.
pub fn refusal(refusal: &Refusal) -> Vec<u8> {
    let text = match refusal.status {
        403 => "Forbidden",
        405 => "Method Not Allowed",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "Bad Request",
    };
    let body = format!("{}\n", refusal.reason);
    format!(
        "HTTP/1.1 {} {text}\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\n\
         Connection: close\r\n\r\n{body}",
        refusal.status,
        body.len()
    )
    .into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const KEY: &str = "dGhlIHNhbXBsZSBub25jZQ==";

    fn request(extra: &str) -> String {
        format!(
            "GET / HTTP/1.1\r\nHost: 127.0.0.1:8765\r\nUpgrade: websocket\r\nConnection: keep-alive, Upgrade\r\n\
             Sec-WebSocket-Key: {KEY}\r\nSec-WebSocket-Version: 13\r\n{extra}\r\n"
        )
    }

    fn status(bytes: &str) -> Option<u16> {
        match decide(bytes.as_bytes(), &OriginPolicy::default()) {
            Handshake::Refuse(r) => Some(r.status),
            Handshake::Accept(_) => Some(101),
            Handshake::Incomplete => None,
        }
    }

    #[test]
    fn the_rfc_example_key_gives_the_rfc_accept_value() {
        // RFC 6455 §1.3.
        match decide(
            request("Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n").as_bytes(),
            &OriginPolicy::default(),
        ) {
            Handshake::Accept(a) => {
                assert_eq!(a.accept_key, "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");
                assert_eq!(a.subprotocol, "foxglove.sdk.v1");
                let response = String::from_utf8(switching(&a)).unwrap_or_default();
                assert!(response.starts_with("HTTP/1.1 101 "), "{response}");
                assert!(response.contains("Sec-WebSocket-Accept: s3pPLMBiTxaQ9kYGzzhZRbK+xOo=\r\n"));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn requests_and_their_answers() {
        let cases: [(&str, Option<u16>); 12] = [
            ("Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n", Some(101)),
            (
                "Sec-WebSocket-Protocol: x, foxglove.websocket.v1, foxglove.sdk.v1\r\n",
                Some(101),
            ),
            ("Sec-WebSocket-Protocol: foxglove.sdk.v1.1\r\n", Some(400)),
            ("", Some(400)),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: https://app.foxglove.dev\r\n",
                Some(101),
            ),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: http://localhost:8080\r\n",
                Some(101),
            ),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: http://[::1]:3000\r\n",
                Some(101),
            ),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: https://evil.example\r\n",
                Some(403),
            ),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: http://localhost.evil.example\r\n",
                Some(403),
            ),
            ("Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: null\r\n", Some(403)),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nOrigin: a\r\nOrigin: b\r\n",
                Some(400),
            ),
            (
                "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\nSec-WebSocket-Version: 8\r\n",
                Some(400),
            ),
        ];
        for (extra, want) in cases {
            assert_eq!(status(&request(extra)), want, "{extra:?}");
        }
        assert_eq!(status("GET / HTTP/1.1\r\nHost: x\r\n\r\n"), Some(400), "plain HTTP");
        assert_eq!(status("GET / HTTP/1.1\r\nHost: x\r\n"), None, "half a request");
        assert_eq!(status("\x16\x03\x01\x02\x00"), Some(400), "TLS");
        let long = format!("GET / HTTP/1.1\r\nX: {}\r\n", "a".repeat(MAX_REQUEST_BYTES));
        assert_eq!(status(&long), Some(431));
        let many: String = (0..40).map(|i| format!("X{i}: y\r\n")).collect();
        assert_eq!(status(&request(&many)), Some(431));
        let post = request("Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n").replacen("GET", "POST", 1);
        assert_eq!(status(&post), Some(405));
        let response = String::from_utf8(refusal(&Refusal::new(400, "why"))).unwrap_or_default();
        assert!(response.starts_with("HTTP/1.1 400 Bad Request\r\n") && response.ends_with("\r\n\r\nwhy\n"));
    }

    #[test]
    fn configured_origins_are_allowed_exactly() {
        let policy = OriginPolicy::with_extra(&["https://Lichtblick.example:8443".to_owned()]);
        assert!(policy.allows(Some("https://lichtblick.example:8443")));
        assert!(!policy.allows(Some("https://lichtblick.example")));
        assert!(policy.allows(None));
        assert!(policy.allows(Some("https://localhost")));
        assert!(policy.allows(Some("http://[::1]")));
        assert!(!policy.allows(Some("http://localhost:")));
        assert!(!policy.allows(Some("ftp://localhost")));
    }

    fn arb_header() -> impl Strategy<Value = String> {
        prop_oneof![
            Just("Upgrade: websocket".to_owned()),
            Just("Connection: Upgrade".to_owned()),
            Just(format!("Sec-WebSocket-Key: {KEY}")),
            Just("Sec-WebSocket-Version: 13".to_owned()),
            Just("Sec-WebSocket-Protocol: foxglove.sdk.v1".to_owned()),
            Just("Sec-WebSocket-Protocol: foxglove.websocket.v1".to_owned()),
            "Origin: [a-z]{1,5}://[a-z0-9.:\\[\\]]{0,20}",
            "[A-Za-z-]{1,12}: [ -~]{0,30}",
        ]
    }

    proptest! {
        /// Any bytes: no panic, and an accepted request has every header the RFC needs, an
        /// allowed origin and one of our subprotocols.
        #[test]
        fn any_bytes_decide_without_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decide(&bytes, &OriginPolicy::default());
        }

        #[test]
        fn a_request_is_accepted_only_when_complete_and_allowed(
            headers in proptest::collection::vec(arb_header(), 0..10),
            method in prop_oneof![Just("GET".to_owned()), Just("POST".to_owned()), "[A-Z]{1,7}"],
        ) {
            let text = format!("{method} / HTTP/1.1\r\nHost: h\r\n{}\r\n", headers.iter().map(|h| format!("{h}\r\n")).collect::<String>());
            let policy = OriginPolicy::default();
            let has = |prefix: &str| headers.iter().filter(|h| h.to_ascii_lowercase().starts_with(&prefix.to_ascii_lowercase())).count();
            match decide(text.as_bytes(), &policy) {
                Handshake::Accept(a) => {
                    prop_assert_eq!(method.as_str(), "GET");
                    prop_assert!(has("Upgrade: websocket") >= 1 && has("Connection: Upgrade") >= 1);
                    prop_assert_eq!(has("Sec-WebSocket-Key:"), 1);
                    prop_assert_eq!(has("Sec-WebSocket-Version:"), 1);
                    prop_assert!(SUBPROTOCOLS.contains(&a.subprotocol));
                    prop_assert!(has("Origin:") <= 1);
                    let origin = headers.iter().find_map(|h| h.strip_prefix("Origin: "));
                    prop_assert!(policy.allows(origin));
                    prop_assert_eq!(a.head_len, text.len());
                }
                Handshake::Refuse(r) => prop_assert!([400, 403, 405, 431].contains(&r.status)),
                Handshake::Incomplete => prop_assert!(false, "a complete head is not incomplete"),
            }
        }
    }
}
