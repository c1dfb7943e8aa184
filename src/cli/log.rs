//! The log lines of the live nodes: each goes to stderr as it always has (`gbar estimator: …`)
//! and, once the process has a ROS 2 node, to `/rosout` as well (rcl_interfaces/msg/Log, the
//! logger named as the node, the line without its `gbar <node>: ` prefix), so that
//! rqt_console, `ros2 topic echo /rosout` and bags see what the shift sees on the terminal.

use std::sync::Mutex;

pub use gbar::transport::ros2::{LogLevel, RosLogger};

static ROSOUT: Mutex<Option<RosLogger>> = Mutex::new(None);

/// How long a node waits at its end for its `/rosout` lines to reach the readers discovery
/// knows (see [`RosLogger::flush`]; no wait when nobody reads `/rosout`).
pub const ROSOUT_FLUSH: std::time::Duration = std::time::Duration::from_secs(2);

/// From now on, also publish the log lines with `logger` (the process's ROS 2 node). Keep the
/// guard until the node's end, declared after what owns the node (so that it is dropped
/// first): its drop flushes the lines to the readers and stops publishing them.
#[must_use = "the lines are flushed and the logger released when the guard is dropped"]
pub fn to_rosout(logger: Option<RosLogger>) -> RosoutGuard {
    if let Some(l) = logger {
        *ROSOUT.lock().unwrap_or_else(|e| e.into_inner()) = Some(l);
    }
    RosoutGuard
}

/// See [`to_rosout`].
pub struct RosoutGuard;

impl Drop for RosoutGuard {
    fn drop(&mut self) {
        let logger = ROSOUT.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(l) = logger {
            l.flush(ROSOUT_FLUSH);
        }
    }
}

/// Write one log line.
pub fn write(level: LogLevel, line: &str) {
    eprintln!("{line}");
    if let Some(l) = ROSOUT.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
        // "gbar estimator: run 1 …" → "run 1 …": the node is the logger's name.
        let msg = line
            .strip_prefix("gbar ")
            .and_then(|rest| rest.split_once(": "))
            .map_or(line, |(_, m)| m);
        l.log(level, msg);
    }
}

/// `node_log!(Info, "gbar estimator: …", args)`: [`write`] a formatted line.
macro_rules! node_log {
    ($level:ident, $($arg:tt)+) => {
        $crate::cli::log::write($crate::cli::log::LogLevel::$level, &format!($($arg)+))
    };
}
pub(crate) use node_log;
