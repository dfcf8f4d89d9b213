//! NatNet frames as poses: a datagram (decoded by the `natnet` crate) becomes the frame's time
//! and each requested rigid body's position and roll/pitch/yaw, and frame times are made to
//! increase across reconnections. `driver.natnet` adds the sockets; the fuzz target and the
//! tests feed datagrams here directly.

use natnet::{Decoder, FrameOfData, Message};

/// One frame of data, as rows of the driver's output.
#[derive(Debug, Clone, PartialEq)]
pub struct Poses {
    /// The frame's own timestamp (seconds since Motive started), in ns; saturated, 0 for NaN.
    pub t_ns: i64,
    /// Per requested body: px, py, pz in m and roll, pitch, yaw in rad (NaN while untracked).
    pub values: Vec<f64>,
    /// How many of the requested bodies were absent or untracked in this frame.
    pub untracked: u64,
}

/// Decodes one datagram: `Ok(None)` for a well-formed message that is not a frame of data.
pub fn poses(
    decoder: Decoder,
    datagram: &[u8],
    bodies: &[i32],
) -> Result<Option<Poses>, natnet::Error> {
    let Message::FrameOfData(frame) = decoder.parse(datagram)?.into_message() else {
        return Ok(None);
    };
    let mut values = Vec::with_capacity(6 * bodies.len());
    let mut untracked = 0;
    for &id in bodies {
        if !pose_row(&frame, id, &mut values) {
            untracked += 1;
        }
    }
    Ok(Some(Poses {
        t_ns: (frame.timing.timestamp * 1e9).round() as i64,
        values,
        untracked,
    }))
}

/// Position and roll/pitch/yaw (intrinsic Z-Y-X) of a pose; NaN when not tracked.
fn pose_row(frame: &FrameOfData, id: i32, row: &mut Vec<f64>) -> bool {
    let Some(body) = frame
        .rigid_bodies
        .iter()
        .find(|b| b.id == id && b.tracking_valid())
    else {
        row.extend([f64::NAN; 6]);
        return false;
    };
    let [x, y, z, w] = body.orientation.map(f64::from);
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let (roll, pitch, yaw) = q.euler_angles();
    row.extend(body.position.map(f64::from));
    row.extend([roll, pitch, yaw]);
    true
}

/// Frame times made to increase across reconnections.
#[derive(Debug, Default)]
pub struct FrameClock {
    offset_ns: i64,
    last_ns: Option<i64>,
}

impl FrameClock {
    /// The stamp for a frame at `t_ns`, or `None` for a late datagram. After a reconnection
    /// (`fresh`) a clock that went back (Motive restarted) continues from the last stamp.
    /// The arithmetic saturates: a frame's timestamp is the server's to choose, and one at
    /// the end of the i64 range (292 years) must not overflow. Stamps still only increase; after
    /// a saturation, frames may be dropped as late.
    pub fn stamp(&mut self, t_ns: i64, fresh: bool) -> Option<i64> {
        let t = t_ns.saturating_add(self.offset_ns);
        match self.last_ns {
            Some(last) if t <= last && fresh => {
                let next = last.checked_add(1)?;
                self.offset_ns = self.offset_ns.saturating_add(next.saturating_sub(t));
                self.last_ns = Some(next);
            }
            Some(last) if t <= last => return None,
            _ => self.last_ns = Some(t),
        }
        self.last_ns
    }

    /// The last stamp given, if any.
    pub fn last_ns(&self) -> Option<i64> {
        self.last_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_clock_drops_late_frames_and_rebases_after_a_restart() {
        let mut c = FrameClock::default();
        assert_eq!(c.stamp(100, true), Some(100));
        assert_eq!(c.stamp(200, false), Some(200));
        assert_eq!(c.stamp(150, false), None);
        // Motive restarted: its clock is back at 10; the stream continues after 200.
        assert_eq!(c.stamp(10, true), Some(201));
        assert_eq!(c.stamp(20, false), Some(211));
    }

    #[test]
    fn frame_clock_saturates_at_the_ends_of_its_range() {
        // A timestamp of 1e300 s saturates to i64::MAX; a restart then had `last + 1` overflow.
        let mut c = FrameClock::default();
        assert_eq!(c.stamp(i64::MAX, true), Some(i64::MAX));
        assert_eq!(c.stamp(0, true), None);
        assert_eq!(c.stamp(5, false), None);
        // A clock back at i64::MIN after a restart had `last + 1 - t` overflow.
        let mut c = FrameClock::default();
        assert_eq!(c.stamp(10, true), Some(10));
        assert_eq!(c.stamp(i64::MIN, true), Some(11));
        // The offset saturated: what follows is late rather than out of order.
        assert_eq!(c.stamp(i64::MIN + 1, false), None);
    }
}
