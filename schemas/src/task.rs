//! LIBERO task identifiers.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// A LIBERO benchmark suite.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// Same objects, different spatial layouts.
    LiberoSpatial,
    /// Different objects to pick into a basket.
    LiberoObject,
    /// Same scene, different goals.
    LiberoGoal,
    /// Ten long-horizon tasks (LIBERO-Long).
    #[serde(rename = "libero_10")]
    Libero10,
    /// The ninety short tasks LIBERO-100 is pre-trained on.
    #[serde(rename = "libero_90")]
    Libero90,
}

impl Suite {
    /// Every suite, in the study's order.
    pub const ALL: [Suite; 5] = [
        Suite::LiberoSpatial,
        Suite::LiberoObject,
        Suite::LiberoGoal,
        Suite::Libero10,
        Suite::Libero90,
    ];

    /// The suite's name as LIBERO spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            Suite::LiberoSpatial => "libero_spatial",
            Suite::LiberoObject => "libero_object",
            Suite::LiberoGoal => "libero_goal",
            Suite::Libero10 => "libero_10",
            Suite::Libero90 => "libero_90",
        }
    }

    /// Number of tasks in the suite.
    pub fn num_tasks(self) -> u32 {
        match self {
            Suite::Libero90 => 90,
            _ => 10,
        }
    }

    /// Control steps an evaluator allows after the wait steps (OpenVLA-OFT and openpi evaluators).
    pub fn max_steps(self) -> u32 {
        match self {
            Suite::LiberoSpatial => 220,
            Suite::LiberoObject => 280,
            Suite::LiberoGoal => 300,
            Suite::Libero10 => 520,
            Suite::Libero90 => 400,
        }
    }
}

impl fmt::Display for Suite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Suite {
    type Err = TaskIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Suite::ALL
            .into_iter()
            .find(|suite| suite.as_str() == s)
            .ok_or_else(|| TaskIdError::UnknownSuite(s.to_owned()))
    }
}

/// A LIBERO task: a suite and the task's index in LIBERO's benchmark order (task order 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TaskId {
    /// The suite.
    pub suite: Suite,
    /// 0-based index into `benchmark.get_task(i)`.
    pub index: u32,
}

/// Why a task id did not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TaskIdError {
    /// Not of the form `<suite>/<index>`.
    #[error("task `{0}` is not of the form <suite>/<index>, e.g. libero_spatial/3")]
    Format(String),
    /// The suite is not a LIBERO suite.
    #[error(
        "unknown suite `{0}`: expected one of libero_spatial, libero_object, libero_goal, libero_10, libero_90"
    )]
    UnknownSuite(String),
    /// The index is past the suite's last task.
    #[error("task index {index} is out of range: {suite} has tasks 0..{}", suite.num_tasks() - 1)]
    IndexOutOfRange {
        /// The suite.
        suite: Suite,
        /// The index given.
        index: u32,
    },
}

impl TaskId {
    /// A checked task id.
    pub fn new(suite: Suite, index: u32) -> Result<Self, TaskIdError> {
        if index >= suite.num_tasks() {
            return Err(TaskIdError::IndexOutOfRange { suite, index });
        }
        Ok(TaskId { suite, index })
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.suite, self.index)
    }
}

impl FromStr for TaskId {
    type Err = TaskIdError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (suite, index) = s
            .split_once('/')
            .ok_or_else(|| TaskIdError::Format(s.to_owned()))?;
        let suite: Suite = suite.parse()?;
        let index: u32 = index
            .parse()
            .map_err(|_| TaskIdError::Format(s.to_owned()))?;
        TaskId::new(suite, index)
    }
}

crate::serde_as_string!(TaskId);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints() {
        let t: TaskId = "libero_object/4".parse().unwrap();
        assert_eq!(t.suite, Suite::LiberoObject);
        assert_eq!(t.index, 4);
        assert_eq!(t.to_string(), "libero_object/4");
    }

    #[test]
    fn serde_names_match_libero() {
        for suite in Suite::ALL {
            let json = serde_json::to_string(&suite).unwrap();
            assert_eq!(json, format!("\"{}\"", suite.as_str()));
            assert_eq!(serde_json::from_str::<Suite>(&json).unwrap(), suite);
        }
    }

    #[test]
    fn rejects_bad_ids_with_reason() {
        let e = "libero_spatial/10".parse::<TaskId>().unwrap_err();
        assert!(e.to_string().contains("0..9"), "{e}");
        let e = "libero_foo/1".parse::<TaskId>().unwrap_err();
        assert!(matches!(e, TaskIdError::UnknownSuite(_)));
        assert!("libero_goal".parse::<TaskId>().is_err());
        assert!("libero_goal/x".parse::<TaskId>().is_err());
        assert!("libero_90/89".parse::<TaskId>().is_ok());
    }
}
