//! The bridge's wire format: one request and one reply per exchange, each a frame
//!
//! ```text
//! b"ARMB" | encoding: b'P' (postcard) or b'J' (JSON) | Envelope<Request or Reply>
//! ```
//!
//! Every envelope carries the protocol version, the FMU's GUID, the instance id, the
//! instance's secret token and a sequence number (DCP's habit), so a stale, foreign,
//! garbled or unauthorised message is refused by name rather than applied. The proxy FMU speaks postcard (compact, serde's); a client
//! in another language may speak JSON, which the server answers in kind (reals that are
//! not finite travel as the strings "NaN", "Infinity", "-Infinity" there, as JSON has no
//! such numbers). The README gives the JSON shapes; the serde definitions below are the
//! source of truth.

use serde::{Deserialize, Serialize};

/// Protocol version; a server refuses any other.
pub const VERSION: u16 = 3;
/// First four bytes of every frame.
pub const MAGIC: &[u8; 4] = b"ARMB";

/// How a frame's envelope is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    Postcard,
    Json,
}

impl Encoding {
    fn tag(self) -> u8 {
        match self {
            Encoding::Postcard => b'P',
            Encoding::Json => b'J',
        }
    }
}

/// The header every message carries, and its body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope<B> {
    pub version: u16,
    /// GUID of the hosted FMU; a server hosting another FMU refuses the message.
    pub guid: String,
    /// Instance id the server gave at `Open`: 32 lowercase hex digits (128 random
    /// bits), empty before.
    pub instance: String,
    /// The instance's secret, from `Opened`; every Step, Reset and Close carries it
    /// (empty on Ping and Open, and in replies other than `Opened`).
    #[serde(default)]
    pub token: String,
    /// Sequence number, increasing per instance; a reply echoes its request's.
    pub seq: u64,
    pub body: B,
}

/// Values to set before an action, by value reference, per base type.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Sets {
    #[serde(with = "real_pairs")]
    pub real: Vec<(u32, f64)>,
    pub integer: Vec<(u32, i32)>,
    pub boolean: Vec<(u32, bool)>,
    pub string: Vec<(u32, String)>,
}

impl Sets {
    pub fn is_empty(&self) -> bool {
        self.real.is_empty()
            && self.integer.is_empty()
            && self.boolean.is_empty()
            && self.string.is_empty()
    }
}

/// Value references to read after an action, per base type.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Gets {
    pub real: Vec<u32>,
    pub integer: Vec<u32>,
    pub boolean: Vec<u32>,
    pub string: Vec<u32>,
}

/// Values read, in the order of the [`Gets`] that asked for them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Values {
    #[serde(with = "reals")]
    pub real: Vec<f64>,
    pub integer: Vec<i32>,
    pub boolean: Vec<bool>,
    pub string: Vec<String>,
}

/// What a client asks. Each is one round trip: a whole initialization, or a whole
/// communication step (inputs, doStep, outputs), never one variable at a time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Request {
    /// Is the server there, and which FMU does it host?
    Ping,
    /// Instantiate, setupExperiment(start), enterInitializationMode, set, exit, get.
    Open {
        name: String,
        #[serde(with = "real")]
        start_time: f64,
        #[serde(with = "opt_real")]
        stop_time: Option<f64>,
        sets: Sets,
        get: Gets,
    },
    /// Set, doStep(t, h), get.
    Step {
        sets: Sets,
        #[serde(with = "real")]
        t: f64,
        #[serde(with = "real")]
        h: f64,
        get: Gets,
    },
    /// fmi2Reset, then as Open on the same instance: setupExperiment(start),
    /// enterInitializationMode, set, exit, get (the way back after a refused doStep).
    Reset {
        #[serde(with = "real")]
        start_time: f64,
        #[serde(with = "opt_real")]
        stop_time: Option<f64>,
        sets: Sets,
        get: Gets,
    },
    /// Terminate and free the instance.
    Close,
}

/// Why a request was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorKind {
    /// Not a frame, or not decodable.
    Malformed,
    /// Another protocol version.
    Version,
    /// The envelope's GUID is not the hosted FMU's.
    Guid,
    /// No such instance (never opened, closed, or the server restarted).
    NoInstance,
    /// Sequence number not above the last one seen for this instance (or a repeat of
    /// it with another request).
    Stale,
    /// The FMU refused the call.
    Fmu,
    /// The request's token is not the instance's: another client's instance.
    Forbidden,
    /// Over one of the server's limits (instances, frame size, list or string length,
    /// requests in flight); nothing was done.
    Limit,
    /// A value reference, value or name the hosted FMU's description does not allow
    /// there (unknown variable, wrong causality, out of range, not finite, NUL byte, a
    /// file outside the server's data directory); nothing was done.
    Invalid,
}

/// What a server answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Reply {
    Pong {
        model_identifier: String,
        model_name: String,
    },
    /// The instance is open (its id in the envelope) and initialized; `token` is the
    /// secret every later request for it must carry.
    Opened {
        token: String,
        /// The last part of the liveliness key the owner declares,
        /// `<base>/lease/<instance>/<lease>` (a second secret; see the server).
        lease: String,
        values: Values,
    },
    Stepped(Values),
    /// Reset and initialized again.
    Reset(Values),
    Closed,
    Error {
        kind: ErrorKind,
        message: String,
    },
}

/// A decoding failure, with the kind a server replies with.
#[derive(Debug, Clone, PartialEq)]
pub struct WireError {
    pub kind: ErrorKind,
    pub message: String,
}

impl std::fmt::Display for WireError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}: {}", self.kind, self.message)
    }
}

impl std::error::Error for WireError {}

fn malformed(message: impl Into<String>) -> WireError {
    WireError {
        kind: ErrorKind::Malformed,
        message: message.into(),
    }
}

/// Encode an envelope as a frame.
pub fn encode<B: Serialize>(e: &Envelope<B>, enc: Encoding) -> Vec<u8> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(MAGIC);
    out.push(enc.tag());
    match enc {
        Encoding::Postcard => {
            out = postcard::to_extend(e, out).expect("postcard encodes any of our types")
        }
        Encoding::Json => {
            serde_json::to_writer(&mut out, e).expect("JSON encodes any of our types")
        }
    }
    out
}

/// Decode a frame: its encoding and envelope. The version is checked here, so a
/// caller only sees envelopes of this protocol.
pub fn decode<B: for<'de> Deserialize<'de>>(
    bytes: &[u8],
) -> Result<(Encoding, Envelope<B>), WireError> {
    if bytes.len() < 5 || &bytes[..4] != MAGIC {
        return Err(malformed(format!(
            "not an armc bridge frame ({} bytes, no ARMB magic)",
            bytes.len()
        )));
    }
    let body = &bytes[5..];
    let (enc, env) = match bytes[4] {
        b'P' => (
            Encoding::Postcard,
            match postcard::take_from_bytes::<Envelope<B>>(body) {
                // One envelope and nothing after it: trailing bytes are not ignored.
                Ok((env, [])) => env,
                Ok((_, rest)) => {
                    return Err(malformed(format!(
                        "postcard: {} bytes after the envelope",
                        rest.len()
                    )))
                }
                // A different version may not even decode: look at its first field.
                Err(e) => {
                    return Err(match postcard::take_from_bytes::<u16>(body) {
                        Ok((v, _)) if v != VERSION => WireError {
                            kind: ErrorKind::Version,
                            message: format!("protocol version {v}, this side speaks {VERSION}"),
                        },
                        _ => malformed(format!("postcard: {e}")),
                    })
                }
            },
        ),
        b'J' => (
            Encoding::Json,
            serde_json::from_slice::<Envelope<B>>(body).map_err(
                |e| match serde_json::from_slice::<serde_json::Value>(body)
                    .ok()
                    .and_then(|v| v.get("version").and_then(|v| v.as_u64()))
                {
                    Some(v) if v != VERSION as u64 => WireError {
                        kind: ErrorKind::Version,
                        message: format!("protocol version {v}, this side speaks {VERSION}"),
                    },
                    _ => malformed(format!("JSON: {e}")),
                },
            )?,
        ),
        t => return Err(malformed(format!("unknown encoding tag {t:#04x}"))),
    };
    if env.version != VERSION {
        return Err(WireError {
            kind: ErrorKind::Version,
            message: format!(
                "protocol version {}, this side speaks {VERSION}",
                env.version
            ),
        });
    }
    Ok((enc, env))
}

/// Reals in a human-readable encoding (JSON): a finite number as a number, NaN and the
/// infinities as the strings "NaN", "Infinity", "-Infinity" (read back either way);
/// postcard carries the IEEE value as is.
mod real {
    use serde::{de, Deserialize, Deserializer, Serializer};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Text {
        Number(f64),
        Name(String),
    }

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if s.is_human_readable() && !v.is_finite() {
            s.serialize_str(if v.is_nan() {
                "NaN"
            } else if *v > 0.0 {
                "Infinity"
            } else {
                "-Infinity"
            })
        } else {
            s.serialize_f64(*v)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        if !d.is_human_readable() {
            return f64::deserialize(d);
        }
        match Text::deserialize(d)? {
            Text::Number(v) => Ok(v),
            Text::Name(n) => match n.as_str() {
                "NaN" => Ok(f64::NAN),
                "Infinity" => Ok(f64::INFINITY),
                "-Infinity" => Ok(f64::NEG_INFINITY),
                _ => Err(de::Error::custom(format!(
                    "{n:?} is not a number (nor \"NaN\", \"Infinity\", \"-Infinity\")"
                ))),
            },
        }
    }

    /// A real inside a container.
    #[derive(Clone, Copy)]
    pub struct R(pub f64);

    impl serde::Serialize for R {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            serialize(&self.0, s)
        }
    }

    impl<'de> Deserialize<'de> for R {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<R, D::Error> {
            deserialize(d).map(R)
        }
    }
}

mod opt_real {
    use super::real::R;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        v.map(R).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        Ok(Option::<R>::deserialize(d)?.map(|r| r.0))
    }
}

mod reals {
    use super::real::R;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|x| R(*x)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<R>::deserialize(d)?.into_iter().map(|r| r.0).collect())
    }
}

mod real_pairs {
    use super::real::R;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &[(u32, f64)], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(v.iter().map(|(r, x)| (*r, R(*x))))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<(u32, f64)>, D::Error> {
        Ok(Vec::<(u32, R)>::deserialize(d)?
            .into_iter()
            .map(|(r, x)| (r, x.0))
            .collect())
    }
}

/// How far into a JSON frame its header is looked for: the fields before `body`.
pub const HEADER_SCAN: usize = 4096;

/// An envelope's header: what the server checks before it queues a frame for an
/// instance (so another client's frames never occupy the owner's queue or worker).
#[derive(Debug, Clone, PartialEq)]
pub struct Header {
    pub version: u16,
    pub guid: String,
    pub instance: String,
    pub token: String,
    pub seq: u64,
    /// Which request the body is, read from its tag alone (None where the tag is not
    /// one this side knows): the router lets a Close or Reset overtake queued steps.
    pub body: Option<BodyTag>,
}

/// The variant of a [`Request`] body, in its declaration order (postcard's tag).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyTag {
    Ping,
    Open,
    Step,
    Reset,
    Close,
}

impl BodyTag {
    const ALL: [BodyTag; 5] = [
        BodyTag::Ping,
        BodyTag::Open,
        BodyTag::Step,
        BodyTag::Reset,
        BodyTag::Close,
    ];

    fn from_name(n: &str) -> Option<BodyTag> {
        BodyTag::ALL.into_iter().find(|t| format!("{t:?}") == n)
    }
}

/// The header fields found before the body (JSON: within [`HEADER_SCAN`] bytes).
#[derive(Default)]
struct Parts {
    version: Option<u64>,
    guid: Option<String>,
    instance: Option<String>,
    token: Option<String>,
    seq: Option<u64>,
    body: bool,
    tag: Option<BodyTag>,
    duplicate: bool,
}

/// Reads a JSON envelope's keys up to `body` and stops there, so a header is read in
/// time bounded by the header, whatever the body holds.
struct HeadVisitor<'a>(&'a mut Parts);

impl<'de> serde::de::Visitor<'de> for HeadVisitor<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an envelope object")
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut m: A) -> Result<(), A::Error> {
        fn put<T>(slot: &mut Option<T>, v: T, dup: &mut bool) {
            *dup |= slot.is_some();
            *slot = Some(v);
        }
        let p = self.0;
        while let Some(k) = m.next_key::<std::borrow::Cow<'de, str>>()? {
            match k.as_ref() {
                "version" => put(&mut p.version, m.next_value()?, &mut p.duplicate),
                "guid" => put(&mut p.guid, m.next_value()?, &mut p.duplicate),
                "instance" => put(&mut p.instance, m.next_value()?, &mut p.duplicate),
                "token" => put(&mut p.token, m.next_value()?, &mut p.duplicate),
                "seq" => put(&mut p.seq, m.next_value()?, &mut p.duplicate),
                "body" => {
                    p.body = true;
                    // A unit variant is its name; any other is a map of one key, its
                    // name: read the name, not what follows.
                    let _ = m.next_value_seed(TagSeed(&mut p.tag));
                    return Ok(());
                }
                _ => {
                    m.next_value::<serde::de::IgnoredAny>()?;
                }
            }
        }
        Ok(())
    }
}

/// Reads a JSON body's variant name into its slot and stops there (the parser's
/// complaint about the unfinished body is expected: the name is in the slot by then).
struct TagSeed<'a>(&'a mut Option<BodyTag>);

impl<'de> serde::de::DeserializeSeed<'de> for TagSeed<'_> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> serde::de::Visitor<'de> for TagSeed<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a request body")
    }
    fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<(), E> {
        *self.0 = BodyTag::from_name(v);
        Ok(())
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut m: A) -> Result<(), A::Error> {
        let k = m.next_key::<std::borrow::Cow<'de, str>>()?;
        *self.0 = k.and_then(|k| BodyTag::from_name(&k));
        Ok(())
    }
}

/// The header fields of a frame, as far as they can be read before its body.
fn parts(bytes: &[u8]) -> Parts {
    let mut p = Parts::default();
    if bytes.len() < 5 || &bytes[..4] != MAGIC {
        return p;
    }
    let body = &bytes[5..];
    match bytes[4] {
        b'J' => {
            use serde::Deserializer as _;
            let scan = &body[..body.len().min(HEADER_SCAN)];
            // Stopping at `body` leaves the object unfinished: the parser's complaint
            // about that is expected, and what was read before it stands.
            let _ = serde_json::Deserializer::from_slice(scan).deserialize_map(HeadVisitor(&mut p));
        }
        b'P' => {
            // Postcard's fields come in declaration order: the header, then the body.
            let _ = (|| -> Option<()> {
                let (v, r) = postcard::take_from_bytes::<u16>(body).ok()?;
                p.version = Some(v as u64);
                let (g, r) = postcard::take_from_bytes::<&str>(r).ok()?;
                p.guid = Some(g.to_string());
                let (i, r) = postcard::take_from_bytes::<&str>(r).ok()?;
                p.instance = Some(i.to_string());
                let (t, r) = postcard::take_from_bytes::<&str>(r).ok()?;
                p.token = Some(t.to_string());
                let (s, r) = postcard::take_from_bytes::<u64>(r).ok()?;
                p.seq = Some(s);
                p.body = true;
                let (tag, _) = postcard::take_from_bytes::<u32>(r).ok()?;
                p.tag = BodyTag::ALL.get(tag as usize).copied();
                Some(())
            })();
        }
        _ => {}
    }
    p
}

/// A frame's header, read without its body: in JSON its fields must come before
/// `body`, within the first [`HEADER_SCAN`] bytes (as this side writes them).
pub fn header(bytes: &[u8]) -> Result<Header, WireError> {
    let p = parts(bytes);
    if let Some(v) = p.version.filter(|v| *v != VERSION as u64) {
        return Err(WireError {
            kind: ErrorKind::Version,
            message: format!("protocol version {v}, this side speaks {VERSION}"),
        });
    }
    if p.duplicate {
        return Err(malformed("a header field given twice"));
    }
    match (p.version, p.guid, p.instance, p.token, p.seq, p.body) {
        (Some(v), Some(guid), Some(instance), token, Some(seq), true) => Ok(Header {
            version: v as u16,
            guid,
            instance,
            token: token.unwrap_or_default(),
            seq,
            body: p.tag,
        }),
        _ => Err(malformed(format!(
            "no envelope header: version, guid, instance, token and seq must come before \
             the body (JSON: within the first {HEADER_SCAN} bytes)"
        ))),
    }
}

/// The sequence number of a frame that did not decode (another version, or with a
/// body this side does not know), read from its envelope's header; 0 if even that
/// cannot be read. A refusal echoes it, so the client can match the reply.
pub fn seq_hint(bytes: &[u8]) -> u64 {
    parts(bytes).seq.unwrap_or(0)
}

/// The encoding a frame says it is in (JSON when it says nothing readable), to answer
/// a refused frame in kind without decoding it.
pub fn encoding_of(bytes: &[u8]) -> Encoding {
    match bytes.get(4) {
        Some(b'P') if bytes.starts_with(MAGIC) => Encoding::Postcard,
        _ => Encoding::Json,
    }
}

#[cfg(test)]
mod tests;
