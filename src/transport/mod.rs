//! Adapters from the live nodes (`crate::live`) to the transports: iceoryx2 shared memory
//! ([`iox2`]) and ROS 2 topics ([`ros2`]). Each implements the traits of `crate::live` and
//! nothing else: the physics and the node logic do not know which one carries their messages.

pub mod iox2;
pub mod ros2;

use std::fmt;
use std::str::FromStr;

/// A transport of the live nodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Transport {
    /// iceoryx2 shared memory (this machine).
    Iox2,
    /// ROS 2 topics over DDS.
    Ros2,
}

impl Transport {
    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iox2 => "iox2",
            Transport::Ros2 => "ros2",
        }
    }
}

impl fmt::Display for Transport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Transport {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "iox2" => Ok(Transport::Iox2),
            "ros2" => Ok(Transport::Ros2),
            _ => Err(format!("unknown transport `{s}`, expected iox2 or ros2")),
        }
    }
}

/// Parse a comma-separated list such as `iox2,ros2` (no repeats, at least one).
pub fn parse_list(s: &str) -> Result<Vec<Transport>, String> {
    let mut out: Vec<Transport> = Vec::new();
    for part in s.split(',') {
        let t: Transport = part.trim().parse()?;
        if out.contains(&t) {
            return Err(format!("transport `{t}` given twice in `{s}`"));
        }
        out.push(t);
    }
    Ok(out)
}
