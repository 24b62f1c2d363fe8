//! The input in force at the wheels under a latency: the one held, and the one on its way with
//! the time it arrives.
//!
//! One type for both sides of the loop: the plant keeps the input that really acts on the car,
//! the controller its own account of the same (what it sent and when it will arrive), which it
//! needs for delay compensation and for the Governor's transition. With the same latencies the
//! two agree exactly (an actuator fault the controller cannot see is where they part).
//!
//! Times are compared with a tolerance of `1e-9 Ts`, so that a latency that is a multiple of
//! `Ts` arrives at the sample it is due.

use crate::vehicle::NU;

/// The input in force and the one on its way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Actuation {
    /// The input acting now.
    pub u: [f64; NU],
    /// The input sent and not yet arrived, with its arrival time, s.
    pub pending: Option<(f64, [f64; NU])>,
}

impl Actuation {
    /// Holding `u`, nothing on its way.
    pub fn new(u: [f64; NU]) -> Self {
        Actuation { u, pending: None }
    }

    /// At the start of the sample at `t`: an input due by now has arrived.
    pub fn arrive(&mut self, t: f64, ts: f64) {
        if let Some((ta, un)) = self.pending {
            if ta <= t + 1e-9 * ts {
                self.u = un;
                self.pending = None;
            }
        }
    }

    /// `u` sent at `t`, arriving `latency` later (at once when it is 0).
    pub fn send(&mut self, t: f64, latency: f64, u: [f64; NU]) {
        if latency > 0.0 {
            self.pending = Some((t + latency, u));
        } else {
            self.u = u;
        }
    }

    /// The switch inside the sample `[t, t + Ts)`: how long after `t` the pending input arrives,
    /// and that input (`None`: the held one acts over the whole sample).
    pub fn switch(&self, t: f64, ts: f64) -> Option<(f64, [f64; NU])> {
        self.pending.filter(|(ta, _)| *ta < t + ts * (1.0 - 1e-9)).map(|(ta, u)| ((ta - t).max(0.0), u))
    }

    /// The time average of the input over `[t, t + Ts)`: the held one until the switch, the new
    /// one after.
    pub fn mean(&self, t: f64, ts: f64) -> [f64; NU] {
        match self.switch(t, ts) {
            Some((tau, un)) => std::array::from_fn(|i| (tau * self.u[i] + (ts - tau) * un[i]) / ts),
            None => self.u,
        }
    }

    /// The input in force at the end of the sample `[t, t + Ts)`.
    pub fn at_end(&self, t: f64, ts: f64) -> [f64; NU] {
        self.switch(t, ts).map_or(self.u, |(_, un)| un)
    }

    /// At the end of the sample `[t, t + Ts)`: a switch inside it has happened.
    pub fn end_sample(&mut self, t: f64, ts: f64) {
        if let Some((_, un)) = self.switch(t, ts) {
            self.u = un;
            self.pending = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_input_arrives_after_its_latency_and_the_mean_weighs_the_two() {
        let ts = 0.02;
        let mut a = Actuation::new([0.0, 0.0]);
        a.send(0.0, 0.005, [1.0, -1.0]);
        assert_eq!(a.u, [0.0, 0.0]);
        // a quarter of the sample on the old input, three quarters on the new
        assert_eq!(a.switch(0.0, ts), Some((0.005, [1.0, -1.0])));
        let m = a.mean(0.0, ts);
        assert!((m[0] - 0.75).abs() < 1e-15 && (m[1] + 0.75).abs() < 1e-15, "{m:?}");
        a.end_sample(0.0, ts);
        assert_eq!((a.u, a.pending), ([1.0, -1.0], None));
        // a latency of two samples: nothing inside the first sample, arrives at the second
        a.send(0.02, 0.04, [2.0, 0.0]);
        assert_eq!(a.switch(0.02, ts), None);
        a.end_sample(0.02, ts);
        assert_eq!(a.u, [1.0, -1.0]);
        a.arrive(0.06, ts);
        assert_eq!((a.u, a.pending), ([2.0, 0.0], None));
        // no latency: at once
        a.send(0.08, 0.0, [3.0, 3.0]);
        assert_eq!(a.u, [3.0, 3.0]);
    }
}
