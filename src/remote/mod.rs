//! The bridge's commands: `armc serve` (host an FMU on a Zenoh session), `armc router`
//! and `armc latency` (the closed loop with the controller behind the bridge, swept
//! over an emulated link's delay).
//!
//! They are the only part of `armc` that needs Eclipse Zenoh, more than half of its
//! dependency tree, so they are built with the `bridge` feature
//! (`cargo build --release --features bridge`) and the first `simulate` does not wait
//! for them. Without the feature the commands still parse and refuse with that line.

mod args;
pub mod table;

pub use args::{LatencyArgs, ModeArg, RouterArgs, ServeArgs};
pub use table::{print, write_outputs, LatencyRow};

#[cfg(feature = "bridge")]
mod latency;
#[cfg(feature = "bridge")]
mod serve;

#[cfg(feature = "bridge")]
pub use latency::latency;
#[cfg(feature = "bridge")]
pub use serve::{free_port, router, serve, session_options, LocalServer};

/// What a command of the bridge says in an `armc` built without it.
#[cfg(not(feature = "bridge"))]
fn without_bridge(command: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "armc {command} needs the bridge (Eclipse Zenoh), which this armc was built without \
         to keep the first build short: build it with `cargo build --release --features bridge` \
         (or run `cargo run --release --features bridge -- {command} ...`)"
    )
}

/// `armc serve` in a build without the bridge: refused, with the command that builds it.
#[cfg(not(feature = "bridge"))]
pub fn serve(_: &ServeArgs) -> anyhow::Result<()> {
    Err(without_bridge("serve"))
}

/// `armc router` in a build without the bridge: refused, with the command that builds it.
#[cfg(not(feature = "bridge"))]
pub fn router(_: &RouterArgs) -> anyhow::Result<()> {
    Err(without_bridge("router"))
}

/// `armc latency` in a build without the bridge: refused, with the command that builds it.
#[cfg(not(feature = "bridge"))]
pub fn latency(_: &LatencyArgs) -> anyhow::Result<Vec<LatencyRow>> {
    Err(without_bridge("latency"))
}

#[cfg(all(test, not(feature = "bridge")))]
mod tests {
    use super::*;
    use clap::Parser as _;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    #[test]
    fn without_the_bridge_its_commands_parse_and_say_how_to_build_them() {
        let a = Cli::try_parse_from(["armc", "--name", "lab"])
            .unwrap()
            .serve;
        let e = serve(&a).unwrap_err().to_string();
        assert!(e.contains("armc serve needs the bridge"), "{e}");
        assert!(e.contains("--features bridge"), "{e}");
    }
}
