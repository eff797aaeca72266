//! The client side of the bridge: one session to a server, and the request/reply
//! exchange with the checks that make a stale or foreign reply an error, not a value.

use crate::session::{open_session, Mode, SessionOptions};
use crate::wire::{self, Encoding, Envelope, Gets, Reply, Request, Sets, Values};
use anyhow::{anyhow, bail, Result};
use std::time::Duration;
use zenoh::Wait;

/// Where the server is and how long to wait for it.
#[derive(Debug, Clone)]
pub struct ClientOptions {
    pub session: SessionOptions,
    /// The server's name (second key level). Default "armc".
    pub server: String,
    /// Longest wait for any reply, s. Default 2. Range (0, 3600].
    pub timeout: f64,
}

impl Default for ClientOptions {
    fn default() -> Self {
        ClientOptions {
            session: SessionOptions {
                mode: Mode::Client,
                connect: vec!["tcp/127.0.0.1:7447".into()],
                ..SessionOptions::default()
            },
            server: "armc".into(),
            timeout: 2.0,
        }
    }
}

/// A step request on its way (real-time mode): poll it with [`Client::poll`].
pub struct Pending {
    pub seq: u64,
    /// End of the step that sent it (simulation time).
    pub t_end: f64,
    pub sent: std::time::Instant,
    rx: zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
}

/// What a pending request has become.
pub enum Poll {
    /// Nothing yet.
    Waiting,
    /// The reply (or the server's refusal).
    Ready(Result<Values>),
    /// No reply will come (timeout, or no server).
    Gone,
}

/// A connected client of one server, for one FMU (its GUID).
pub struct Client {
    session: zenoh::Session,
    base: String,
    guid: String,
    timeout: Duration,
    seq: u64,
    instance: String,
    /// The instance's secret (from Opened), carried by every later request.
    token: String,
    /// Declared once per instance: repeated steps skip the key's parsing and routing.
    querier: Option<zenoh::query::Querier<'static>>,
    /// This client's liveliness token for its instance: when this session ends (or
    /// the process dies), the server frees the instance at once.
    lease: Option<zenoh::liveliness::LivelinessToken>,
    /// Model identifier the server reported.
    pub model_identifier: String,
}

impl Client {
    /// Open the session and ping the server; fails at once if nothing listens on the
    /// endpoint (client mode), within the timeout if no server answers, and if the
    /// server hosts another FMU than `guid`.
    pub fn connect(o: &ClientOptions, guid: &str) -> Result<Client> {
        if !(o.timeout > 0.0 && o.timeout <= 3600.0) {
            bail!("timeout {} s must be in (0, 3600]", o.timeout);
        }
        let session = open_session(&o.session)?;
        let mut c = Client {
            session,
            base: format!("{}/{}", o.session.prefix, o.server),
            guid: guid.to_string(),
            timeout: Duration::from_secs_f64(o.timeout),
            seq: 0,
            instance: String::new(),
            token: String::new(),
            querier: None,
            lease: None,
            model_identifier: String::new(),
        };
        match c.exchange("ping", Request::Ping)? {
            Reply::Pong {
                model_identifier, ..
            } => c.model_identifier = model_identifier,
            r => bail!("ping: unexpected reply {r:?}"),
        }
        Ok(c)
    }

    /// Change the longest wait for a reply (applies to the next request).
    pub fn set_timeout(&mut self, seconds: f64) {
        if seconds > 0.0 && seconds.is_finite() {
            self.timeout = Duration::from_secs_f64(seconds);
            if self.querier.is_some() {
                let _ = self.declare_querier();
            }
        }
    }

    fn declare_querier(&mut self) -> Result<()> {
        let key = format!("{}/{}", self.base, self.instance);
        self.querier = None;
        let q = self
            .session
            .declare_querier(key.clone())
            .timeout(self.timeout)
            .wait()
            .map_err(|e| anyhow!("declaring a querier on {key}: {e}"))?;
        self.querier = Some(q);
        Ok(())
    }

    /// The instance id the server gave (empty before `open`).
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The instance's secret token (empty before `open`).
    pub fn token(&self) -> &str {
        &self.token
    }

    /// Send a frame to `<base>/<key>`: through the instance's querier for its steps,
    /// else a plain get; the replies come on the returned channel.
    fn query(
        &self,
        key: &str,
        frame: Vec<u8>,
    ) -> Result<zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>> {
        match &self.querier {
            Some(q) if key != "ping" && key != "open" => q.get().payload(frame).wait(),
            _ => self
                .session
                .get(format!("{}/{key}", self.base))
                .payload(frame)
                .timeout(self.timeout)
                .wait(),
        }
        .map_err(|e| anyhow!("query {}/{key}: {e}", self.base))
    }

    /// The envelope of the next request: this client's GUID and instance, the next
    /// sequence number.
    fn next(&mut self, body: Request) -> Envelope<Request> {
        self.seq += 1;
        Envelope {
            version: wire::VERSION,
            guid: self.guid.clone(),
            instance: self.instance.clone(),
            token: self.token.clone(),
            seq: self.seq,
            body,
        }
    }

    /// One round trip: send `body` to `<base>/<key>`, wait for the one reply, check its
    /// header. A server-side refusal comes back as an error with the server's message.
    pub fn exchange(&mut self, key: &str, body: Request) -> Result<Reply> {
        let env = self.next(body);
        let replies = self.query(key, wire::encode(&env, Encoding::Postcard))?;
        // The channel closes at the query's timeout; the extra margin only guards
        // against a runtime that never closes it.
        let reply = match replies.recv_timeout(self.timeout + Duration::from_millis(500)) {
            Ok(Some(r)) => r,
            Ok(None) => bail!(
                "no reply from {}/{key} within {:.3} s",
                self.base,
                self.timeout.as_secs_f64()
            ),
            Err(_) => bail!(
                "no server answers on {}/{key} (none running, or it stopped)",
                self.base
            ),
        };
        let sample = reply.result().map_err(|e| {
            let text = e
                .payload()
                .try_to_string()
                .map(|s| s.into_owned())
                .unwrap_or_default();
            anyhow!(
                "{}/{key}: {}",
                self.base,
                if text.is_empty() {
                    "error reply".into()
                } else {
                    text
                }
            )
        })?;
        let bytes = sample.payload().to_bytes();
        let (_, back) = wire::decode::<Reply>(&bytes)
            .map_err(|e| anyhow!("reply from {}/{key}: {e}", self.base))?;
        if let Reply::Error { kind, message } = &back.body {
            bail!("server refused: {kind:?}: {message}");
        }
        if back.seq != self.seq {
            bail!(
                "reply for sequence {} while waiting for {}",
                back.seq,
                self.seq
            );
        }
        if back.guid != self.guid && !matches!(back.body, Reply::Pong { .. }) {
            bail!(
                "reply from an FMU with GUID {}, not {}",
                back.guid,
                self.guid
            );
        }
        if let Reply::Pong { .. } = back.body {
            if back.guid != self.guid {
                bail!(
                    "the server hosts an FMU with GUID {}, not this one's {}",
                    back.guid,
                    self.guid
                );
            }
        }
        if let Reply::Opened { token, lease, .. } = &back.body {
            self.instance = back.instance.clone();
            self.token = token.clone();
            self.declare_querier()?;
            let key = format!("{}/lease/{}/{lease}", self.base, self.instance);
            self.lease = Some(
                self.session
                    .liveliness()
                    .declare_token(key.clone())
                    .wait()
                    .map_err(|e| anyhow!("declaring the liveliness token {key}: {e}"))?,
            );
        } else if back.instance != self.instance {
            bail!(
                "reply for instance {}, not {}",
                back.instance,
                self.instance
            );
        }
        Ok(back.body)
    }

    /// Instantiate and initialize remotely (one round trip), returning `get`'s values.
    pub fn open(
        &mut self,
        name: &str,
        start_time: f64,
        stop_time: Option<f64>,
        sets: Sets,
        get: Gets,
    ) -> Result<Values> {
        match self.exchange(
            "open",
            Request::Open {
                name: name.into(),
                start_time,
                stop_time,
                sets,
                get,
            },
        )? {
            Reply::Opened { values, .. } => Ok(values),
            r => bail!("open: unexpected reply {r:?}"),
        }
    }

    /// One communication step (one round trip).
    pub fn step(&mut self, sets: Sets, t: f64, h: f64, get: Gets) -> Result<Values> {
        let key = self.instance.clone();
        match self.exchange(&key, Request::Step { sets, t, h, get })? {
            Reply::Stepped(v) => Ok(v),
            r => bail!("step: unexpected reply {r:?}"),
        }
    }

    /// fmi2Reset and initialize again (one round trip): the way back after the FMU
    /// refused a step.
    pub fn reset(
        &mut self,
        start_time: f64,
        stop_time: Option<f64>,
        sets: Sets,
        get: Gets,
    ) -> Result<Values> {
        let key = self.instance.clone();
        match self.exchange(
            &key,
            Request::Reset {
                start_time,
                stop_time,
                sets,
                get,
            },
        )? {
            Reply::Reset(v) => Ok(v),
            r => bail!("reset: unexpected reply {r:?}"),
        }
    }

    /// Send one step without waiting (real-time mode).
    pub fn send_step(&mut self, sets: Sets, t: f64, h: f64, get: Gets) -> Result<Pending> {
        let env = self.next(Request::Step { sets, t, h, get });
        let rx = self.query(&self.instance, wire::encode(&env, Encoding::Postcard))?;
        Ok(Pending {
            seq: self.seq,
            t_end: t + h,
            sent: std::time::Instant::now(),
            rx,
        })
    }

    /// Has the reply of `p` arrived? Checks its header like [`Client::exchange`].
    pub fn poll(&self, p: &Pending) -> Poll {
        let reply = match p.rx.try_recv() {
            Ok(Some(r)) => r,
            Ok(None) => return Poll::Waiting,
            Err(_) => return Poll::Gone,
        };
        let check = || -> Result<Values> {
            let sample = reply
                .result()
                .map_err(|_| anyhow!("error reply (timeout)"))?;
            let (_, back) = wire::decode::<Reply>(&sample.payload().to_bytes())?;
            if back.seq != p.seq || back.instance != self.instance || back.guid != self.guid {
                bail!(
                    "reply header does not match its request (seq {} for {})",
                    back.seq,
                    p.seq
                );
            }
            match back.body {
                Reply::Stepped(v) => Ok(v),
                Reply::Error { kind, message } => bail!("server refused: {kind:?}: {message}"),
                r => bail!("step: unexpected reply {r:?}"),
            }
        };
        Poll::Ready(check())
    }

    /// Terminate and free the remote instance.
    pub fn close(&mut self) -> Result<()> {
        if self.instance.is_empty() {
            return Ok(());
        }
        let key = self.instance.clone();
        let r = self.exchange(&key, Request::Close);
        self.instance.clear();
        self.token.clear();
        self.querier = None;
        self.lease = None;
        match r? {
            Reply::Closed => Ok(()),
            r => bail!("close: unexpected reply {r:?}"),
        }
    }

    /// Close the session (its threads and sockets).
    pub fn shutdown(self) -> Result<()> {
        self.session
            .close()
            .wait()
            .map_err(|e| anyhow!("closing the session: {e}"))
    }
}
