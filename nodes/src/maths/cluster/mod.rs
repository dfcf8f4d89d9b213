//! Grouping segments: DBSCAN and the subgoals made from its clusters (paper 000 §III-C),
//! and how well clusters match labelled classes.

pub mod dbscan;
pub mod omm;
pub mod score;
pub mod subgoals;
