//! Run an FMI 2.0 Co-Simulation FMU on another host over Eclipse Zenoh.
//!
//! A [`server`] hosts the FMU; the proxy FMU (crate `armc-proxy`) forwards an
//! importer's calls to it through the [`client`], one request per communication step
//! in the [`wire`] format; [`link`] emulates delay, jitter and loss in simulation time.

pub mod catalog;
#[cfg(feature = "zenoh")]
pub mod client;
pub mod fmu_messages;
pub mod import;
pub mod link;
pub mod proxy_spec;
#[cfg(feature = "zenoh")]
pub mod secure;
#[cfg(feature = "zenoh")]
pub mod server;
#[cfg(feature = "zenoh")]
pub mod session;
pub mod wire;
