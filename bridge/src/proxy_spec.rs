//! The proxy FMU's own variables, declared once: the bundler writes them into the
//! proxy's modelDescription.xml, the proxy library serves them by these references.

/// Base type of a proxy variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Real,
    Integer,
    String,
}

/// One variable the proxy adds to its target's.
#[derive(Debug, Clone, Copy)]
pub struct ProxyVar {
    pub name: &'static str,
    pub vr: u32,
    pub kind: Kind,
    /// "parameter" or "output".
    pub causality: &'static str,
    /// "fixed", "tunable" or "discrete".
    pub variability: &'static str,
    /// Start value as written to the XML (parameters only).
    pub start: &'static str,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub unit: Option<&'static str>,
    pub description: &'static str,
}

/// First value reference of the proxy's variables (a target's stay below it).
pub const VR_BASE: u32 = 0x4000_0000;

pub const MODE: u32 = VR_BASE;
pub const DELAY: u32 = VR_BASE + 1;
pub const JITTER: u32 = VR_BASE + 2;
pub const LOSS: u32 = VR_BASE + 3;
pub const BURST: u32 = VR_BASE + 4;
pub const SEED: u32 = VR_BASE + 5;
pub const TIMEOUT: u32 = VR_BASE + 6;
pub const ENDPOINT: u32 = VR_BASE + 7;
pub const SERVER: u32 = VR_BASE + 8;
pub const PREFIX: u32 = VR_BASE + 9;
pub const COMPENSATE: u32 = VR_BASE + 10;
pub const UPLINK_LOSS: u32 = VR_BASE + 11;
pub const AGE: u32 = VR_BASE + 20;
pub const LOST: u32 = VR_BASE + 21;
pub const HELD: u32 = VR_BASE + 22;
pub const LATE: u32 = VR_BASE + 23;
pub const FALLBACK: u32 = VR_BASE + 24;
pub const RTT: u32 = VR_BASE + 25;
pub const UPLINK_LOST: u32 = VR_BASE + 26;

#[allow(clippy::too_many_arguments)]
const fn p(
    name: &'static str,
    vr: u32,
    kind: Kind,
    variability: &'static str,
    start: &'static str,
    range: Option<(f64, f64)>,
    unit: Option<&'static str>,
    description: &'static str,
) -> ProxyVar {
    let (min, max) = match range {
        Some((a, b)) => (Some(a), Some(b)),
        None => (None, None),
    };
    ProxyVar {
        name,
        vr,
        kind,
        causality: "parameter",
        variability,
        start,
        min,
        max,
        unit,
        description,
    }
}

const fn o(
    name: &'static str,
    vr: u32,
    kind: Kind,
    unit: Option<&'static str>,
    description: &'static str,
) -> ProxyVar {
    ProxyVar {
        name,
        vr,
        kind,
        causality: "output",
        variability: "discrete",
        start: "",
        min: None,
        max: None,
        unit,
        description,
    }
}

/// The table. Endpoint, server and prefix start from the FMU's resources/bridge.json
/// (or the ARMC_BRIDGE_* environment variables) at fmi2Instantiate, which checks the
/// server is there; setting them before fmi2ExitInitializationMode reconnects.
pub const VARIABLES: &[ProxyVar] = &[
    p("bridge.mode", MODE, Kind::Integer, "fixed", "0", Some((0.0, 2.0)), None,
      "0: lock-step (each step's remote result is used at once: the local run, bit for bit); 1: emulated link (bridge.delay, jitter, loss applied in simulation time); 2: real time (requests are not awaited; each step uses the newest reply that has arrived; the master paces the wall clock)"),
    p("bridge.compensate", COMPENSATE, Kind::Integer, "fixed", "0", Some((0.0, 1.0)), None,
      "1: latency compensation (Bemporad 1998): for each output X[i] the target publishes a plan X_plan[k,i] (outputs plan_dt, plan_len, optional plan_start), the proxy gives element k = floor((age - plan_start) / plan_dt) of the newest result; past the plan it holds the last element (counted in bridge.fallback)"),
    p("bridge.delay", DELAY, Kind::Real, "fixed", "0", Some((0.0, 1.0)), Some("s"),
      "Emulated round-trip delay (mode 1): a step's result is used this long after the step that sent its inputs"),
    p("bridge.jitter", JITTER, Kind::Real, "fixed", "0", Some((0.0, 1.0)), Some("s"),
      "Standard deviation of the emulated delay (Gaussian, clipped at 0; mode 1)"),
    p("bridge.loss", LOSS, Kind::Real, "fixed", "0", Some((0.0, 0.999)), None,
      "Long-run fraction of replies lost (mode 1)"),
    p("bridge.uplink_loss", UPLINK_LOSS, Kind::Real, "fixed", "0", Some((0.0, 0.999)), None,
      "Long-run fraction of requests lost on the way to the server (mode 1): the remote FMU steps on its previous inputs, missing that sample; same burst model as bridge.loss, its own seeded stream"),
    p("bridge.burst", BURST, Kind::Real, "fixed", "1", Some((1.0, 1000.0)), None,
      "Mean loss burst length in messages: 1 independent (Bernoulli), more bursty (Gilbert)"),
    p("bridge.seed", SEED, Kind::Integer, "fixed", "1", Some((0.0, 2147483647.0)), None,
      "Seed of the emulated jitter and loss"),
    p("bridge.timeout", TIMEOUT, Kind::Real, "tunable", "2", Some((0.001, 3600.0)), Some("s"),
      "Longest wait for the server's reply to one request; past it the call returns fmi2Error"),
    p("bridge.endpoint", ENDPOINT, Kind::String, "fixed", "tcp/127.0.0.1:7447", None, None,
      "Zenoh endpoint(s) to connect to in client mode (a router or the server), comma separated"),
    p("bridge.server", SERVER, Kind::String, "fixed", "armc", None, None,
      "Name of the bridge server (second key level)"),
    p("bridge.prefix", PREFIX, Kind::String, "fixed", "armc", None, None,
      "First key level, so several studies share a router without crosstalk"),
    o("bridge.age", AGE, Kind::Real, Some("s"),
      "Age of the remote result in use: the time since the step that sent its inputs ended (0 in lock-step)"),
    o("bridge.lost", LOST, Kind::Integer, None, "Replies lost so far (emulated link)"),
    o("bridge.uplink_lost", UPLINK_LOST, Kind::Integer, None,
      "Requests lost so far on the way to the server (emulated link): steps the remote FMU took on its previous inputs"),
    o("bridge.held", HELD, Kind::Integer, None,
      "Steps that ended with no newer result, so the outputs were held"),
    o("bridge.late", LATE, Kind::Integer, None,
      "Replies dropped because a newer one had arrived by the same step (or earlier): out of order, or two in one step"),
    o("bridge.fallback", FALLBACK, Kind::Integer, None,
      "Steps whose result was older than the published plan (compensation held its last element)"),
    o("bridge.rtt", RTT, Kind::Real, Some("s"),
      "Wall-clock round trip of the newest reply received"),
];

/// The proxy variable with this reference.
pub fn find(vr: u32) -> Option<&'static ProxyVar> {
    VARIABLES.iter().find(|v| v.vr == vr)
}
