//! One module per subcommand, each with its clap `Args` and its `execute`.

pub mod breakdown;
pub mod coverage;
pub mod geolocation;
pub mod paper;
pub mod protocols;
