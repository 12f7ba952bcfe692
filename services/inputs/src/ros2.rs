//! ROS 2 bags: rosbag2 with the MCAP storage plugin (an `.mcap` file, or a bag directory
//! of `metadata.yaml` and its `.mcap` files, read in the order the metadata lists them),
//! schemas in `ros2msg`, messages in CDR (docs/inputs/ros2.md).
//!
//! - [`msgdef`] parses the `.msg` text a channel's schema carries (the MCAP format
//!   registry's `ros2msg`, <https://mcap.dev/spec/registry#ros2msg>);
//! - [`cdr`] decodes a message from those definitions, fields read by name (no compiled-in
//!   `px4_msgs` layouts: they change between PX4 versions);
//! - [`bag`] streams the MCAP records (MCAP spec, <https://mcap.dev/spec>) and maps the
//!   topics under each vehicle's namespace `/<vehicle>/` to log format v1.
//!
//! The MCAP records are cut out by the `mcap` crate's sans-io `LinearReader` (chunks, CRCs,
//! decompression, a record length limit) and their fields parsed here with every length
//! checked against the record. The decoder is our own: the Rust CDR crates (`cdr`,
//! `serde_cdr`) deserialise into compiled-in types, and the `.msg`-driven decoders on
//! crates.io build a dynamic value tree per message (an allocation per field), where a
//! calibration needs a few fields of millions of messages.
//!
//! # Examples
//!
//! ```no_run
//! use boresight_inputs::ros2::{Topics, open_bag};
//! use boresight_inputs::source::Record;
//! use boresight_inputs::vehicle::VehicleSettings;
//!
//! let settings = |_: &boresight_schemas::VehicleId| VehicleSettings::default();
//! let mut bag = open_bag("exercise_bag".as_ref(), &settings, &Topics::default(), None)?;
//! for record in bag.by_ref() {
//!     if let Record::Message(m) = record {
//!         println!("{} {}", m.kind().as_str(), m.stamp_ns());
//!     }
//! }
//! println!("{:?}", bag.summary());
//! # Ok::<(), boresight_inputs::source::OpenError>(())
//! ```

pub mod bag;
pub mod cdr;
pub mod msgdef;

pub use bag::{BagReader, Topics, is_ros2_bag, open_bag};
