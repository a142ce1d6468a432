//! Lane commitment (model.md C21): which of the host's candidates is executed, so that a
//! lane change once begun is completed or aborted back to its origin lane, the target
//! lane does not flip between consecutive plans without a stated cost margin, and a lane
//! just left is not taken again within a cool-down.
//!
//! The host's candidates (C15) keep their costs and probabilities; only the choice of the
//! executed one changes: the cheapest among the *allowed* lanes, kept over the previous
//! target unless it is cheaper by more than
//! `max(lane_switch_margin, lane_switch_fraction * |J_previous|)`, and has been so, for
//! the same lane, in every plan for `lane_switch_persistence_s`. Allowed: during a
//! change its origin and target only; otherwise every lane but the one last left, for
//! `lane_reversal_cooldown_s` after that change ended. Zero margins, persistence and
//! cool-down give the plain argmin of C15.

use crate::MAX_CANDIDATES;
use crate::config::ControlConfig;
use crate::time::SimTime;

/// A lane change in progress, or the lane the host keeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Commitment {
    /// The lane the host is in or leaves.
    origin: usize,
    /// The lane it is committed to (= `origin` when it keeps its lane).
    target: usize,
    /// The lane last left and when the change away from it ended.
    left: Option<(usize, SimTime)>,
    /// The lane that has beaten the target by the margin in every plan since when.
    challenger: Option<(usize, SimTime)>,
    /// Whether anything was committed yet.
    started: bool,
}

impl Default for Commitment {
    fn default() -> Self {
        Self::new()
    }
}

/// Where the host is, as the commitment sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostLane {
    /// The lane whose band holds the host's centre.
    pub lane: usize,
    /// Whether it is settled there (near the centre, little lateral speed).
    pub settled: bool,
}

impl Commitment {
    /// Nothing committed.
    pub const fn new() -> Self {
        Self {
            origin: 0,
            target: 0,
            left: None,
            challenger: None,
            started: false,
        }
    }

    /// The lane committed to, if any.
    pub fn target(&self) -> Option<usize> {
        self.started.then_some(self.target)
    }

    /// Whether a lane change is in progress.
    pub fn changing(&self) -> bool {
        self.started && self.origin != self.target
    }

    /// The executed lane among the candidates with `costs` (`valid` ones) at `now`, and
    /// the commitment updated with it.
    pub fn choose(
        &mut self,
        costs: &[f32; MAX_CANDIDATES],
        valid: &[bool; MAX_CANDIDATES],
        host: HostLane,
        now: SimTime,
        c: &ControlConfig,
    ) -> usize {
        let first = !self.started;
        if first {
            self.origin = host.lane;
            self.target = host.lane;
            self.started = true;
        }
        // A change ends once the host is settled in its target.
        if self.changing() && host.lane == self.target && host.settled {
            self.left = Some((self.origin, now));
            self.origin = self.target;
        }
        // A host that got into another lane than either end of its change (a fault,
        // noise, a restart) starts over from there.
        if host.lane != self.origin && host.lane != self.target {
            self.origin = host.lane;
            self.target = host.lane;
        }
        let cooling = self
            .left
            .filter(|(_, at)| now.secs_since(*at) < c.lane_reversal_cooldown_s as f64);
        let allowed = |lane: usize| {
            valid[lane]
                && costs[lane].is_finite()
                && if self.changing() {
                    lane == self.origin || lane == self.target
                } else {
                    cooling.is_none_or(|(l, _)| l != lane) || lane == host.lane
                }
        };
        let mut best: Option<usize> = None;
        for lane in 0..MAX_CANDIDATES {
            if allowed(lane) && best.is_none_or(|b| costs[lane] < costs[b]) {
                best = Some(lane);
            }
        }
        let Some(best) = best else {
            // Nothing allowed is valid: the plain cheapest valid candidate.
            return argmin(costs, valid).unwrap_or(host.lane);
        };
        let keep = self.target;
        // The challenger survives this plan only if it is cheaper by the margin and has
        // not yet been so for the persistence time.
        let mut challenger = None;
        let chosen = if allowed(keep) && keep != best {
            let margin = c
                .lane_switch_margin
                .max(c.lane_switch_fraction * costs[keep].abs());
            if costs[best] < costs[keep] - margin {
                // Cheaper by the margin: taken once it has been so, for this lane, in
                // every plan for the persistence time. The candidates' costs jump by
                // hundreds between consecutive plans in dense traffic (the best
                // responses stop at their iteration cap), and a margin alone let the
                // target flip left, right and back within a second.
                let since = match self.challenger {
                    Some((lane, since)) if lane == best => since,
                    _ => now,
                };
                // The first plan of a run has nothing to persist against: it decides.
                if first || now.secs_since(since) >= c.lane_switch_persistence_s as f64 - 1e-6 {
                    best
                } else {
                    challenger = Some((best, since));
                    keep
                }
            } else {
                keep
            }
        } else {
            best
        };
        self.challenger = challenger;
        if chosen != self.target {
            if self.changing() && chosen == self.origin {
                // Aborted back to the origin lane.
                self.target = self.origin;
            } else {
                self.origin = if self.changing() {
                    self.origin
                } else {
                    host.lane
                };
                self.target = chosen;
            }
        }
        chosen
    }
}

/// The cheapest valid, finite entry.
fn argmin(costs: &[f32; MAX_CANDIDATES], valid: &[bool; MAX_CANDIDATES]) -> Option<usize> {
    (0..MAX_CANDIDATES)
        .filter(|&l| valid[l] && costs[l].is_finite())
        .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The defaults without the persistence time (the tests of the margins and the
    /// cool-down decide in one plan).
    fn cfg() -> ControlConfig {
        ControlConfig {
            lane_switch_persistence_s: 0.0,
            ..ControlConfig::default()
        }
    }

    fn at(lane: usize, settled: bool) -> HostLane {
        HostLane { lane, settled }
    }

    const ALL: [bool; 3] = [true, true, true];

    #[test]
    fn small_cost_differences_do_not_flip_the_target() {
        let mut m = Commitment::new();
        let t = SimTime(0);
        assert_eq!(
            m.choose(&[100.0, 90.0, 95.0], &ALL, at(1, true), t, &cfg()),
            1
        );
        // Left becomes a little cheaper: kept in the centre.
        assert_eq!(
            m.choose(&[100.0, 90.0, 88.0], &ALL, at(1, true), t, &cfg()),
            1
        );
        // Much cheaper: changes.
        assert_eq!(
            m.choose(&[100.0, 90.0, 60.0], &ALL, at(1, true), t, &cfg()),
            2
        );
        assert!(m.changing());
    }

    #[test]
    fn a_change_begun_is_completed_or_aborted_to_its_origin() {
        let mut m = Commitment::new();
        let c = cfg();
        m.choose(&[100.0, 90.0, 10.0], &ALL, at(1, true), SimTime(0), &c);
        // Mid-change the right lane becomes by far the cheapest: not a candidate.
        let k = m.choose(&[0.0, 90.0, 50.0], &ALL, at(1, false), SimTime(1), &c);
        assert_eq!(k, 2);
        // Aborting to the centre (the origin) is possible when it is cheaper by the margin.
        let k = m.choose(&[0.0, 20.0, 50.0], &ALL, at(2, false), SimTime(2), &c);
        assert_eq!(k, 1);
        assert!(!m.changing());
    }

    #[test]
    fn the_lane_just_left_is_not_taken_again_during_the_cool_down() {
        let mut m = Commitment::new();
        let c = cfg();
        let s = |t: f64| SimTime((t * 1e9) as i64);
        m.choose(&[100.0, 90.0, 10.0], &ALL, at(1, true), s(0.0), &c);
        // Settled in the left lane at 5 s: the change ends.
        assert_eq!(
            m.choose(&[100.0, 90.0, 10.0], &ALL, at(2, true), s(5.0), &c),
            2
        );
        assert!(!m.changing());
        // The centre much cheaper 3 s later: kept out until the cool-down is over.
        assert_eq!(
            m.choose(&[100.0, 10.0, 90.0], &ALL, at(2, true), s(8.0), &c),
            2
        );
        assert_eq!(
            m.choose(&[100.0, 10.0, 90.0], &ALL, at(2, true), s(15.5), &c),
            1
        );
    }

    #[test]
    fn a_cheaper_lane_is_taken_only_once_it_has_stayed_cheaper() {
        let mut m = Commitment::new();
        let c = ControlConfig::default();
        assert!(c.lane_switch_persistence_s >= 0.2);
        let s = |t: f64| SimTime((t * 1e9) as i64);
        // The first plan decides at once (here: to keep its lane).
        assert_eq!(
            m.choose(&[100.0, 90.0, 95.0], &ALL, at(1, true), s(0.0), &c),
            1
        );
        // The left lane much cheaper for one plan, then the right for one: neither is
        // taken.
        assert_eq!(
            m.choose(&[100.0, 90.0, 10.0], &ALL, at(1, true), s(0.1), &c),
            1
        );
        assert_eq!(
            m.choose(&[10.0, 90.0, 100.0], &ALL, at(1, true), s(0.2), &c),
            1
        );
        // The left lane cheaper in every plan: taken after the persistence time.
        let mut t = 0.3;
        while t < 0.3 + c.lane_switch_persistence_s as f64 - 0.05 {
            assert_eq!(
                m.choose(&[100.0, 90.0, 10.0], &ALL, at(1, true), s(t), &c),
                1,
                "at {t}"
            );
            t += 0.1;
        }
        assert_eq!(
            m.choose(
                &[100.0, 90.0, 10.0],
                &ALL,
                at(1, true),
                s(0.3 + c.lane_switch_persistence_s as f64),
                &c
            ),
            2
        );
    }

    #[test]
    fn the_first_plan_of_a_run_needs_no_persistence() {
        let mut m = Commitment::new();
        let c = ControlConfig::default();
        assert_eq!(
            m.choose(&[100.0, 90.0, 10.0], &ALL, at(1, true), SimTime(0), &c),
            2
        );
        assert!(m.changing());
    }

    #[test]
    fn without_margins_it_is_the_plain_argmin() {
        let mut c = cfg();
        c.lane_switch_margin = 0.0;
        c.lane_switch_fraction = 0.0;
        c.lane_switch_persistence_s = 0.0;
        c.lane_reversal_cooldown_s = 0.0;
        let mut m = Commitment::new();
        assert_eq!(
            m.choose(&[3.0, 2.0, 1.0], &ALL, at(1, true), SimTime(0), &c),
            2
        );
        assert_eq!(
            m.choose(
                &[3.0, 2.0, 2.5],
                &[true, true, false],
                at(1, false),
                SimTime(0),
                &c
            ),
            1
        );
    }
}
