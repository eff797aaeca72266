//! `armc`: the command-line tool of the project.

use anyhow::{Context as _, Result};
use armc::{adapt, figures, fmus, generate, plant_sim, predict, remote, simulate};
use clap::{Parser, Subcommand};
use fmi2_export::bundle::Platform;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "armc",
    version,
    about = "Active relative motion canceling: heart-motion prediction, MPC and a PHANToM plant as FMI 2.0 FMUs"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Build the FMU libraries (release) and write each FMU to target/fmu/<modelIdentifier>.fmu
    Bundle {
        /// Output folder [default: target/fmu]
        #[arg(long)]
        out: Option<PathBuf>,
        /// Use the libraries already built instead of running cargo build
        #[arg(long)]
        no_build: bool,
        /// Platforms to carry binaries for, comma separated (linux64, win64: cross-built
        /// with MinGW-w64; a platform whose toolchain is missing is left out with one line)
        #[arg(long, default_value = "linux64,win64")]
        platforms: String,
    },
    /// Write a seeded heart-motion record (t,x,y,z CSV, beat marks, settings)
    Generate(generate::GenerateArgs),
    /// Evaluate heart-motion predictors on a t,x,y,z record: error per lead time
    Predict(predict::PredictArgs),
    /// The paper's Figures 1, 5, 6, 7 on a record: table (text, CSV, JSON) and SVG plot
    Figure(figures::FigureArgs),
    /// Recovery of each predictor after a heart-rate step and after premature beats,
    /// with and without change detection
    Adapt(adapt::AdaptArgs),
    /// The closed loop (controller FMU + plant FMU, Rust master): end-effector error per
    /// reference source (the paper's Table I)
    Simulate(simulate::SimulateArgs),
    /// Write the proxy FMU of any Co-Simulation FMU: the same variables and GUID, each step one request to an `armc serve` hosting it
    Proxy {
        /// The target FMU (.fmu)
        fmu: std::path::PathBuf,
        /// Output folder [default: target/fmu]
        #[arg(long)]
        out: Option<std::path::PathBuf>,
        /// Endpoint the proxy connects to by default (its resources/bridge.json)
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        connect: String,
        /// Server name
        #[arg(long, default_value = "armc")]
        server: String,
        /// Key prefix
        #[arg(long, default_value = "armc")]
        prefix: String,
        /// Platforms to carry the proxy's binary for, comma separated (linux64, win64)
        #[arg(long, default_value = "linux64,win64")]
        platforms: String,
    },
    /// Host an FMU (default: the controller) for remote instances over Eclipse Zenoh (the bridge server)
    Serve(remote::ServeArgs),
    /// A zenoh router in this process (zenohd's job): servers and proxies as its clients (--mode client --connect)
    Router(remote::RouterArgs),
    /// The closed loop with the controller FMU behind the Zenoh bridge, swept over an emulated link's round-trip delay: table and plot
    Latency(remote::LatencyArgs),
    /// Print an FMU's modelDescription.xml: one the project builds (phantom_plant,
    /// armc_controller, armc_heart, armc_controller_proxy) or any .fmu path; without
    /// MODEL, list the project's FMUs
    Describe {
        /// Model identifier or path to an .fmu
        model: Option<String>,
        /// Print the variable table as Markdown instead (as in the README)
        #[arg(long)]
        markdown: bool,
    },
    /// Step any Co-Simulation FMU at a fixed step with inputs from a CSV; every output
    /// as CSV (the project's one-FMU master, e.g. for the win64 binaries under wine)
    RunFmu(armc::run_fmu::RunFmuArgs),
    /// Run the plant FMU for a while at 2 kHz under a joint PD + gravity-compensation
    /// controller (Rust master, fmi crate) beside the library itself; print speed and errors
    PlantSim {
        /// The plant FMU [default: target/fmu/phantom_plant.fmu, bundled first if absent]
        #[arg(long)]
        fmu: Option<PathBuf>,
        /// Simulated time, s (0 < duration <= 3600)
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// Write the FMU run's trace (t, q, tau, tip) as CSV
        #[arg(long)]
        csv: Option<PathBuf>,
        /// Print the result as JSON instead of a table
        #[arg(long)]
        json: bool,
    },
}

fn main() {
    use clap::{CommandFactory, FromArgMatches};
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    // Before any thread is started: every FMU unpacked from here on goes into a
    // directory of this process's own, removed at exit and on Ctrl-C / SIGTERM.
    let scratch = match armc::scratch::install() {
        Ok(s) => Some(s),
        Err(e) => {
            eprintln!("armc: warning: {e:#}; FMUs unpack into the temp directory as is");
            None
        }
    };
    armc::fmu_log::install();
    let sub = matches
        .subcommand()
        .map(|(_, m)| m.clone())
        .unwrap_or_default();
    quiet_broken_pipe();
    // Errors are for people: the message chain, no backtrace, a non-zero exit.
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(cli, &sub)));
    drop(scratch);
    match r {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            eprintln!("armc: error: {e:#}");
            std::process::exit(1);
        }
        // The reader of stdout went away (`armc predict | head`): it wanted no more.
        Err(p) if is_broken_pipe(p.as_ref()) => std::process::exit(0),
        Err(p) => std::panic::resume_unwind(p),
    }
}

/// Whether a panic is `print!`'s on a closed stdout (EPIPE): what `armc ... | head`
/// does to every table a command prints, and not a fault of armc's.
fn is_broken_pipe(payload: &(dyn std::any::Any + Send)) -> bool {
    let msg = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied());
    msg.is_some_and(|m| {
        m.starts_with("failed printing to stdout")
            && (m.contains("(os error 32)") || m.contains("(os error 232)"))
    })
}

/// Keep the default panic report for everything but a closed stdout, which ends the
/// command quietly (the scratch directory is still removed as the stack unwinds).
fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !is_broken_pipe(info.payload()) && !bridge::import::is_quiet() {
            default(info)
        }
    }));
}

fn run(cli: Cli, m: &clap::ArgMatches) -> Result<()> {
    match cli.command {
        Cmd::Bundle {
            out,
            no_build,
            platforms,
        } => {
            let targets = fmus::targets();
            let wanted = Platform::parse_list(&platforms)
                .map_err(anyhow::Error::msg)
                .context("--platforms")?;
            let platforms = if no_build {
                fmus::built_platforms(&targets, &wanted)
            } else {
                fmus::build_libraries(&targets, &wanted, fmus::Libraries::WithProxy)?
            };
            let out = out.unwrap_or_else(fmus::default_fmu_dir);
            let names = |p: &[Platform]| p.iter().map(|p| p.folder()).collect::<Vec<_>>().join(",");
            println!(
                "{:<24} {:>10}  {:<38}  {:<13}  path",
                "FMU", "bytes", "GUID", "platforms"
            );
            for b in fmus::bundle(&targets, &out, &platforms)? {
                println!(
                    "{:<24} {:>10}  {:<38}  {:<13}  {}",
                    b.model_identifier,
                    b.bytes,
                    b.guid,
                    names(&b.platforms),
                    b.path.display()
                );
            }
            for id in fmus::PROXIED {
                let (path, pid) = fmus::bundle_proxy(
                    &out.join(format!("{id}.fmu")),
                    &out,
                    &armc::proxy_fmu::ProxyEndpoint::default(),
                    &platforms,
                )?;
                let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                println!(
                    "{:<24} {:>10}  {:<38}  {:<13}  {}",
                    pid,
                    bytes,
                    "(target's GUID)",
                    names(&platforms),
                    path.display()
                );
            }
            let ssp = out.join("armc_loop.ssp");
            armc::ssp::write_ssp(&out, &ssp)?;
            println!(
                "{:<24} {:>10}  {:<38}  {:<13}  {}",
                "armc_loop (SSP)",
                std::fs::metadata(&ssp).map(|m| m.len()).unwrap_or(0),
                "",
                names(&platforms),
                ssp.display()
            );
        }
        Cmd::Generate(a) => {
            let (n, beats) = generate::run(&a)?;
            println!(
                "wrote {} ({n} samples, {beats} beats), {} and {}",
                a.out.display(),
                generate::beats_path(&a.out).display(),
                a.out.with_extension("json").display()
            );
        }
        Cmd::Predict(a) => predict::run(&a, m)?,
        Cmd::Figure(a) => figures::run(&a, m)?,
        Cmd::Adapt(a) => adapt::run(&a)?,
        Cmd::Simulate(a) => simulate::run(&a)?,
        Cmd::Serve(a) => remote::serve(&a)?,
        Cmd::Router(a) => remote::router(&a)?,
        Cmd::Proxy {
            fmu,
            out,
            connect,
            server,
            prefix,
            platforms,
        } => {
            let wanted = Platform::parse_list(&platforms)
                .map_err(anyhow::Error::msg)
                .context("--platforms")?;
            let ep = armc::proxy_fmu::ProxyEndpoint {
                connect,
                server,
                prefix,
                ..Default::default()
            };
            // The target is read and checked before anything is built.
            armc::proxy_fmu::read_description(&fmu)
                .and_then(|xml| armc::proxy_fmu::proxy_description(&xml, &ep))
                .with_context(|| format!("making the proxy of {}", fmu.display()))?;
            let platforms =
                fmus::build_libraries(&fmus::targets(), &wanted, fmus::Libraries::WithProxy)?;
            let out = out.unwrap_or_else(fmus::default_fmu_dir);
            let (path, id) = fmus::bundle_proxy(&fmu, &out, &ep, &platforms)?;
            println!("{id}: {}", path.display());
        }
        Cmd::Latency(a) => {
            let rows = remote::latency(&a)?;
            remote::print(&a, &rows)?;
        }
        Cmd::Describe { model, markdown } => fmus::describe(model.as_deref(), markdown)?,
        Cmd::RunFmu(a) => {
            let steps = armc::run_fmu::run(&a)?;
            if let Some(out) = &a.out {
                eprintln!("{steps} steps; outputs in {}", out.display());
            }
        }
        Cmd::PlantSim {
            fmu,
            duration,
            csv,
            json,
        } => {
            if !(duration > 0.0 && duration <= 3600.0) {
                anyhow::bail!("--duration {duration}: must be in (0, 3600] s");
            }
            let path = match fmu {
                Some(p) => p,
                None => fmus::project_fmu("phantom_plant")?,
            };
            let scenario = plant_sim::Scenario {
                duration,
                ..Default::default()
            };
            let mut f = plant_sim::Fmu::load(&path, 0.0)?;
            let via_fmu = plant_sim::run(&mut f, &scenario, true)?;
            let direct = plant_sim::run(&mut plant_sim::direct_default(), &scenario, true)?;
            let identical = via_fmu.trace == direct.trace;
            if let Some(csv) = &csv {
                plant_sim::write_csv(csv, &via_fmu)
                    .with_context(|| format!("writing {}", csv.display()))?;
            }
            let h = scenario.step;
            if json {
                println!(
                    "{{\"duration_s\": {duration}, \"step_s\": {h}, \"steps\": {}, \
                     \"fmu\": {{\"wall_s\": {:.6}, \"realtime_factor\": {:.1}, \"rms_joint_error_rad\": {:e}, \"max_torque_nm\": {}}}, \
                     \"library\": {{\"wall_s\": {:.6}, \"realtime_factor\": {:.1}, \"rms_joint_error_rad\": {:e}, \"max_torque_nm\": {}}}, \
                     \"identical\": {identical}}}",
                    via_fmu.steps,
                    via_fmu.wall_seconds,
                    via_fmu.realtime_factor(h),
                    via_fmu.rms_joint_error,
                    via_fmu.max_torque,
                    direct.wall_seconds,
                    direct.realtime_factor(h),
                    direct.rms_joint_error,
                    direct.max_torque
                );
            } else {
                println!(
                    "PHANToM plant, {duration} s at {:.0} Hz, joint PD + gravity compensation on a sinusoidal reference",
                    1.0 / h
                );
                println!(
                    "{:<22} {:>10} {:>18} {:>20} {:>14}",
                    "run", "wall (s)", "sim s / wall s", "RMS joint err (rad)", "max |tau| N m"
                );
                for (name, r) in [("FMU (fmi crate)", &via_fmu), ("library (no FMI)", &direct)] {
                    println!(
                        "{:<22} {:>10.3} {:>18.1} {:>20.3e} {:>14.4}",
                        name,
                        r.wall_seconds,
                        r.realtime_factor(h),
                        r.rms_joint_error,
                        r.max_torque
                    );
                }
                println!(
                    "FMU and library trajectories identical bit for bit: {}",
                    if identical { "yes" } else { "NO" }
                );
            }
            if !identical {
                anyhow::bail!("the FMU run differs from the library run");
            }
        }
    }
    Ok(())
}
