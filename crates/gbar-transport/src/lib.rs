//! Adapters from the live nodes (`gbar_live`) to the transports: iceoryx2 shared memory
//! ([`iox2`]) and ROS 2 topics ([`ros2`]), and the MCAP recordings of the ROS 2 messages
//! ([`mcap`]). Each implements the traits of `gbar_live` and nothing else: the physics and the
//! node logic do not know which one carries their messages.

pub mod iox2;
pub mod mcap;
pub mod open;
pub mod ros2;
pub mod type_description;

pub use gbar_live::Transport;
pub use gbar_live::transport_list as parse_list;
