//! The command lines of `armc serve`, `armc router` and `armc latency`: always
//! compiled, so `--help` shows them in every build.

use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum ModeArg {
    Peer,
    Client,
}

#[derive(clap::Args, Debug)]
pub struct ServeArgs {
    /// The FMU to host [default: target/fmu/armc_controller.fmu]
    #[arg(long)]
    pub fmu: Option<PathBuf>,
    /// Server name: the second level of its keys (<prefix>/<name>/...)
    #[arg(long, default_value = "armc")]
    pub name: String,
    /// First key level, so studies sharing a router stay apart
    #[arg(long, default_value = "armc")]
    pub prefix: String,
    /// Zenoh mode: peer (listens itself) or client (of a router given by --connect)
    #[arg(long, value_enum, default_value = "peer")]
    pub mode: ModeArg,
    /// Endpoint to listen on (repeatable) [default in peer mode: tcp/127.0.0.1:7447]
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. a zenoh router's
    #[arg(long)]
    pub connect: Vec<String>,
    /// Multicast scouting on (off by default)
    #[arg(long)]
    pub multicast: bool,
    /// A zenoh JSON5 configuration file to start from (the options above override it)
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Secure setup: admit only the users of DIR/users.txt (user:password lines,
    /// zenoh's user-password authentication) under access control that lets no one
    /// else declare this server's keys
    #[arg(long)]
    pub secure: Option<PathBuf>,
    /// Stop after this many seconds (default: run until killed)
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Fault injection: wait this long (ms) before each step, as a hung FMU's doStep
    /// would, to test a client's timeout
    #[arg(long, default_value_t = 0.0)]
    pub stall_ms: f64,
    /// Stall only the instances opened with this instance name (default: all)
    #[arg(long, requires = "stall_ms")]
    pub stall_name: Option<String>,
    /// Free an instance after this many seconds without a request, in [0.05, 86400]
    #[arg(long, default_value_t = 60.0)]
    pub lease: f64,
    /// Most instances open at once, in [1, 100000]
    #[arg(long, default_value_t = 64)]
    pub max_instances: usize,
    /// Largest request frame, bytes, in [4096, 2^30] (zenoh's own message limit is set
    /// 64 KiB above it)
    #[arg(long, default_value_t = 1 << 20)]
    pub max_frame: usize,
    /// Most values set and read in one request, in [1, 1e7]
    #[arg(long, default_value_t = 4096)]
    pub max_values: usize,
    /// Longest string (instance name, String value), bytes, in [16, 2^20]
    #[arg(long, default_value_t = 4096)]
    pub max_string: usize,
    /// Let clients name files (`data_file`) inside this directory only: resolved,
    /// regular files of at most 512 MiB (default: clients may name no file)
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
pub struct RouterArgs {
    /// Endpoint to listen on (repeatable) [default: tcp/127.0.0.1:7447]
    #[arg(long)]
    pub listen: Vec<String>,
    /// A zenoh JSON5 configuration file to start from (the options above override it)
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many seconds (default: run until killed)
    #[arg(long)]
    pub seconds: Option<f64>,
}

#[derive(clap::Args, Debug)]
pub struct LatencyArgs {
    /// Heart-motion record (2 kHz)
    #[arg(long, default_value = "models/heart_default.csv")]
    pub data: PathBuf,
    /// Round-trip delays to sweep, ms, comma separated
    #[arg(long, default_value = "0,5,10,15,20,30,50")]
    pub delays: String,
    /// Delay jitter (SD), ms
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// Reply loss fraction [0, 1)
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Request (uplink) loss fraction [0, 1): the remote controller misses that
    /// sample and steps on its previous inputs
    #[arg(long, default_value_t = 0.0)]
    pub uplink_loss: f64,
    /// Mean loss burst length (1: Bernoulli)
    #[arg(long, default_value_t = 1.0)]
    pub burst: f64,
    /// Seed of jitter and loss
    #[arg(long, default_value_t = 1)]
    pub seed: i32,
    /// The controller's reference source (default: the default predictor)
    #[arg(long, default_value = predictor::predict::Kind::DEFAULT.name())]
    pub reference: String,
    /// Seconds at the start left out of the statistics
    #[arg(long, default_value_t = 4.0)]
    pub warmup: f64,
    /// Simulated seconds (each remote run takes about half of it in wall time on
    /// loopback); the README's table is the whole record, --duration 60
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Use a running server at this endpoint instead of starting one on 127.0.0.1
    #[arg(long)]
    pub connect: Option<String>,
    /// Its name
    #[arg(long, default_value = "armc")]
    pub server: String,
    /// A secure server's setup directory: present the credentials of DIR/client.txt
    /// (user:password); with --connect only
    #[arg(long, requires = "connect")]
    pub secure: Option<PathBuf>,
    /// Also run in real time (the master paces the wall clock, replies are not
    /// awaited) over the real loopback link, with and without compensation
    #[arg(long)]
    pub realtime: bool,
    /// Folder of latency.csv, latency.svg and latency.png
    #[arg(long, default_value = "out/figures")]
    pub out: PathBuf,
    #[command(flatten)]
    pub figures: crate::plot::FigureArgs,
    /// Print JSON instead of a table
    #[arg(long)]
    pub json: bool,
    /// Runs at once (each its own FMU instances, the remote ones their own instance on
    /// the server): the same figures as one at a time; the real-time runs go alone,
    /// after. Default: one per core. Range [1, 256]
    #[arg(long)]
    pub jobs: Option<usize>,
}

impl LatencyArgs {
    /// Runs at once: `--jobs`, or one per core.
    pub fn jobs(&self) -> usize {
        self.jobs
            .unwrap_or_else(crate::simulate::parallel::default_jobs)
    }
}
