//! Who may change live parameters from Foxglove (`[monitor] foxglove_control`), pure: the
//! policy, the control token and each client's right, decided once at its handshake.
//!
//! `"off"` (the default) refuses every change, `"loopback"` accepts changes from clients whose
//! address is a loopback address, `"token"` from clients that give the token of
//! [`TOKEN_ENV`] as `?token=…` in the WebSocket URL (compared in constant time). The token
//! lives in the monitor's memory only: never in the run folder's files, the MCAP, the logs or an
//! error message. A stop or an e-stop is not a change: it is never refused.

use std::fmt;
use std::net::SocketAddr;
use twip_config::FoxgloveControlName;

/// The environment variable the control token is read from.
pub const TOKEN_ENV: &str = "TWIP_CONTROL_TOKEN";
/// The shortest token accepted, bytes (16 random unreserved characters: ~95 bits).
pub const TOKEN_MIN: usize = 16;
/// The longest token accepted, bytes.
pub const TOKEN_MAX: usize = 256;

/// A secret: its `Debug` never shows it.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    /// Wraps `text`.
    pub fn new(text: &str) -> Self {
        Self(text.to_owned())
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Secret({} bytes)", self.0.len())
    }
}

/// The server's policy, with its token when it is `"token"`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Access {
    /// No parameter changes from Foxglove.
    Off,
    /// Changes from loopback clients.
    Loopback,
    /// Changes from clients that present this token.
    Token(Secret),
}

/// A character a token may hold: RFC 3986 unreserved, so it goes into a URL as it is.
fn unreserved(b: u8) -> bool {
    b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~')
}

impl Access {
    /// The policy of `name`, the token taken from `token` (the value of [`TOKEN_ENV`]) when it is
    /// `"token"`. Err: "token" without a usable token, saying what is needed (never the value).
    pub fn new(name: FoxgloveControlName, token: Option<&str>) -> Result<Self, String> {
        match name {
            FoxgloveControlName::Off => Ok(Self::Off),
            FoxgloveControlName::Loopback => Ok(Self::Loopback),
            FoxgloveControlName::Token => {
                let hint = format!(
                    "monitor.foxglove_control = \"token\" needs the control token in the environment variable \
                     {TOKEN_ENV}: {TOKEN_MIN} to {TOKEN_MAX} characters of A-Z a-z 0-9 - . _ ~ (e.g. \
                     `export {TOKEN_ENV}=$(head -c 24 /dev/urandom | base64 | tr '+/' '-_' | tr -d =)`); it is never \
                     written to a file"
                );
                let Some(t) = token else {
                    return Err(format!("{TOKEN_ENV} is not set: {hint}"));
                };
                if t.len() < TOKEN_MIN || t.len() > TOKEN_MAX {
                    return Err(format!("{TOKEN_ENV} has {} characters: {hint}", t.len()));
                }
                if !t.bytes().all(unreserved) {
                    return Err(format!("{TOKEN_ENV} holds a character outside the allowed set: {hint}"));
                }
                Ok(Self::Token(Secret::new(t)))
            }
        }
    }

    /// The policy of `name` with the token of this process's environment.
    pub fn from_env(name: FoxgloveControlName) -> Result<Self, String> {
        let token = std::env::var(TOKEN_ENV).ok();
        Self::new(name, token.as_deref())
    }

    /// The right of a client at `peer` that gave `token` (None: none) in its URL.
    pub fn right_of(&self, peer: SocketAddr, token: Option<&Secret>) -> Right {
        match self {
            Self::Off => Right::Refused(
                "parameter changes from Foxglove are off for this rig (monitor.foxglove_control = \"off\"; set it \
                 to \"loopback\" or \"token\" to allow them)"
                    .into(),
            ),
            Self::Loopback if peer.ip().is_loopback() => Right::Change,
            Self::Loopback => Right::Refused(format!(
                "parameter changes from Foxglove are accepted from this machine only (monitor.foxglove_control = \
                 \"loopback\"); this client is {peer}"
            )),
            Self::Token(want) => match token {
                Some(given) if same(given.0.as_bytes(), want.0.as_bytes()) => Right::Change,
                Some(_) => Right::Refused(
                    "parameter changes from Foxglove need the control token (monitor.foxglove_control = \"token\"): \
                     the token this client gave in its URL is wrong"
                        .into(),
                ),
                None => Right::Refused(format!(
                    "parameter changes from Foxglove need the control token (monitor.foxglove_control = \"token\"): \
                     connect with ws://host:port/?token=… (the value of {TOKEN_ENV} where the rig runs)"
                )),
            },
        }
    }
}

/// What one client may do besides reading: change parameters, or not and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Right {
    /// It may change live parameters.
    Change,
    /// It may not: the reason, for the `status` of each refused change.
    Refused(String),
}

/// `a == b` in time that depends on the lengths only, not on where they differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    let mut diff = u8::from(a.len() != b.len());
    for (i, &x) in b.iter().enumerate() {
        diff |= x ^ a.get(i).copied().unwrap_or(!x);
    }
    diff == 0
}

/// The token in a request target's query (`/?token=abc&x=1` → `abc`), if any: the first
/// `token` parameter, taken as it is (a token holds unreserved characters only).
pub fn token_in_target(target: &str) -> Option<Secret> {
    let (_, query) = target.split_once('?')?;
    query
        .split('&')
        .find_map(|pair| pair.strip_prefix("token="))
        .map(Secret::new)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GOOD: &str = "abcdefghijklmnop-_.~0123";

    fn at(ip: [u8; 4]) -> SocketAddr {
        SocketAddr::from((ip, 5555))
    }

    #[test]
    fn a_token_policy_needs_a_long_token_and_says_so_without_the_value() {
        for (token, what) in [
            (None, "is not set"),
            (Some("short"), "has 5 characters"),
            (Some("abcdefghijklmnop qr"), "outside"),
        ] {
            let e = Access::new(FoxgloveControlName::Token, token).unwrap_err();
            assert!(e.contains(TOKEN_ENV) && e.contains(what), "{e}");
            assert!(token.is_none_or(|t| !e.contains(t)), "the value leaks: {e}");
        }
        let access = Access::new(FoxgloveControlName::Token, Some(GOOD)).unwrap();
        assert!(!format!("{access:?}").contains(GOOD));
        assert_eq!(Access::new(FoxgloveControlName::Off, None), Ok(Access::Off));
    }

    #[test]
    fn each_policy_gives_each_client_its_right() {
        let loopback = Access::Loopback;
        assert_eq!(loopback.right_of(at([127, 0, 0, 1]), None), Right::Change);
        let Right::Refused(why) = loopback.right_of(at([10, 0, 0, 5]), None) else {
            panic!("a remote client may change parameters");
        };
        assert!(why.contains("10.0.0.5:5555") && why.contains("loopback"), "{why}");
        assert!(matches!(Access::Off.right_of(at([127, 0, 0, 1]), None), Right::Refused(w) if w.contains("\"off\"")));
        let token = Access::new(FoxgloveControlName::Token, Some(GOOD)).unwrap();
        assert_eq!(
            token.right_of(at([10, 0, 0, 5]), Some(&Secret::new(GOOD))),
            Right::Change
        );
        for given in [
            None,
            Some(Secret::new("abcdefghijklmnop-_.~0124")),
            Some(Secret::new("")),
        ] {
            let right = token.right_of(at([127, 0, 0, 1]), given.as_ref());
            assert!(
                matches!(&right, Right::Refused(w) if w.contains("token") && !w.contains(GOOD)),
                "{right:?}"
            );
        }
    }

    #[test]
    fn the_token_is_read_from_the_query() {
        assert_eq!(token_in_target("/?token=abc&x=1"), Some(Secret::new("abc")));
        assert_eq!(token_in_target("/?x=1&token=abc"), Some(Secret::new("abc")));
        assert_eq!(token_in_target("/"), None);
        assert_eq!(token_in_target("/?tokens=abc"), None);
    }

    proptest! {
        #[test]
        fn same_is_equality(a in proptest::collection::vec(any::<u8>(), 0..40), b in proptest::collection::vec(any::<u8>(), 0..40), copy in any::<bool>()) {
            let b = if copy { a.clone() } else { b };
            prop_assert_eq!(same(&a, &b), a == b);
        }
    }
}
