//! Planning nodes: from task structure back to motion a robot can execute.

pub mod scurve;
