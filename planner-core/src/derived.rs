//! What the planner derives from its configuration once, when it is built: the horizon
//! with its knots (C12), the input box (eq. 2), the soft state limits (C1) of the
//! configuration's car, how the per-step risk terms take the bodies (C14) and the risk
//! factors (C5, C8). Every stage
//! reads these instead of re-deriving and re-clamping them per call; the configuration was
//! validated when they were made, so every count is within its capacity.

use crate::config::{PlannerConfig, RiskOffset, RiskSign};
use crate::control::SafeGap;
use crate::dynamics::{InputBounds, StateLimits};
use crate::{HORIZON, MAX_KNOTS};

/// The horizon of a plan (model.md section 1, C12).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Horizon {
    /// Steps, `2..=HORIZON`.
    pub steps: usize,
    /// Step length, s.
    pub dt: f32,
    /// Field time knots, `2..=MAX_KNOTS`, both ends included.
    pub knots: usize,
    /// Step of each knot (the first `knots` entries).
    pub knot_steps: [usize; MAX_KNOTS],
}

impl Horizon {
    /// Of a configuration (counts clamped to their capacity, which validation already
    /// guarantees).
    pub fn of(config: &PlannerConfig) -> Self {
        let steps = config.horizon.steps.clamp(1, HORIZON);
        let knots = config.horizon.knots.clamp(2, MAX_KNOTS);
        let mut knot_steps = [0usize; MAX_KNOTS];
        for (m, ks) in knot_steps.iter_mut().enumerate().take(knots) {
            *ks = config.horizon.knot_step(m).min(steps);
        }
        Self {
            steps,
            dt: config.horizon.dt,
            knots,
            knot_steps,
        }
    }
}

/// Everything derived from the configuration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Derived {
    /// The horizon.
    pub horizon: Horizon,
    /// The input box (eq. 2).
    pub bounds: InputBounds,
    /// The soft state limits (C1).
    pub limits: StateLimits,
    /// Whether the per-step risk terms are taken at the clearance between the two bodies
    /// (each vehicle's own, C24) or at the centre offsets (C14, [`RiskOffset`]).
    pub risk_at_clearance: bool,
    /// Sign of the risk source (C5): 1, or -1 for the printed sign.
    pub risk_sign: f32,
    /// `1 / v_ref_risk^2` (C8).
    pub inv_vr2: f32,
    /// The host's safe-gap term (C22), `None` when its weight is 0.
    pub safe_gap: Option<SafeGap>,
}

impl Derived {
    /// Of a (validated) configuration.
    pub fn of(config: &PlannerConfig) -> Self {
        let d = &config.dynamics;
        Self {
            horizon: Horizon::of(config),
            bounds: InputBounds::from_config(d),
            limits: StateLimits::from_config(d, &config.road),
            risk_at_clearance: matches!(config.control.risk_offset, RiskOffset::Footprint),
            risk_sign: match config.fields.risk_sign {
                RiskSign::Positive => 1.0,
                RiskSign::Literal => -1.0,
            },
            inv_vr2: 1.0 / (config.fields.v_ref_risk * config.fields.v_ref_risk),
            safe_gap: (config.control.weights.gap > 0.0).then_some(SafeGap {
                weight: config.control.weights.gap,
                commit_s: config.safety.commit_s,
                host: (d.jerk_s_max, config.safety.emergency_decel),
                other: (
                    config.safety.other_decel_jerk,
                    config.safety.other_max_decel,
                ),
                fade: 2.0 * config.safety.lateral_margin_m.max(0.05),
                margin: 1.0,
                leader_accel: config.control.gap_leader_acceleration,
            }),
        }
    }
}
