//! The style table (eq. 6, 9, C3): what each discrete driving style emits into the fields,
//! its control weights and desired speed, and the gains of the continuous parameters.
//! What these numbers mean for one vehicle is [`crate::styles::Behaviour::of`]; the table
//! of defaults and the reasoning behind it are in [`crate::styles`].

use super::{ConfigError, serde_struct};
use crate::wire::StyleCode;

serde_struct! {
    /// Parameters of one discrete style (eq. 9 plus control weight and desired speed).
    pub struct StyleParams {
        /// Benefit amplification alpha_B. Range: [0, 100].
        pub benefit_amplitude: f32,
        /// Risk amplification alpha_R. Range: [0, 100].
        pub risk_amplitude: f32,
        /// Benefit kernel decay length along s, m (C4). Range: [1, 2000].
        pub benefit_decay_m: f32,
        /// Risk kernel decay length along s, m (C4). Range: [0.5, 200].
        pub risk_decay_m: f32,
        /// Benefit kernel lateral length, m (C6). Range: [0.05, 20].
        pub benefit_spread_m: f32,
        /// Risk kernel lateral length, m (C6). Range: [0.05, 20].
        pub risk_spread_m: f32,
        /// Control weight r_s on jerk_s^2 (eq. 20). Range: [1e-3, 1e3].
        pub r_s: f32,
        /// Control weight r_d on jerk_d^2 (eq. 20). Range: [1e-3, 1e3].
        pub r_d: f32,
        /// Desired speed, m/s. Range: [1, 70].
        pub desired_speed: f32,
    }
}

impl Default for StyleParams {
    fn default() -> Self {
        StyleTable::default().cooperative
    }
}

serde_struct! {
    /// The map of C3 from continuous parameters to multipliers.
    pub struct ContinuousMap {
        /// Gain of aggressiveness on the benefit sought. Range: [0, 10].
        pub seek_gain: f32,
        /// Gain of aggressiveness on the risk emitted. Range: [0, 10].
        pub emit_gain: f32,
        /// Gain of aggressiveness on the risk avoided. Range: [0, 10].
        pub avoid_gain: f32,
        /// Reaction delay at reaction_time = 1, s. Range: [0, 5].
        pub max_reaction_s: f32,
        /// Social weight at social_awareness = 1. Range: [0, 10].
        pub social_gain: f32,
    }
}

impl Default for ContinuousMap {
    fn default() -> Self {
        Self {
            seek_gain: 1.0,
            emit_gain: 1.0,
            avoid_gain: 1.0,
            max_reaction_s: 1.5,
            social_gain: 1.0,
        }
    }
}

/// What the planner assumes for another vehicle whose desired speed is not given (0 on
/// the wire, C23).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Deserialize, serde::Serialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum UnknownDesiredSpeed {
    /// C23: estimated from what is seen: the larger of its own speed and the median
    /// speed of its lane (a car held up by a slower one wants at least its lane's flow).
    Observed,
    /// The form before: its style's desired speed (27 / 33 / 30 m/s), whatever it drives.
    Style,
}

serde_struct! {
    /// One [`StyleParams`] per discrete style and the continuous map.
    pub struct StyleTable {
        /// theta_c.
        pub conservative: StyleParams,
        /// theta_a.
        pub aggressive: StyleParams,
        /// theta_co.
        pub cooperative: StyleParams,
        /// C3 map.
        pub continuous: ContinuousMap,
        /// Another vehicle's desired speed when the sample gives 0 (C23; the host's 0 is
        /// always its style's).
        pub unknown_desired_speed: UnknownDesiredSpeed,
    }
}

impl Default for StyleTable {
    fn default() -> Self {
        Self {
            conservative: StyleParams {
                benefit_amplitude: 0.8,
                risk_amplitude: 1.0,
                benefit_decay_m: 130.0,
                risk_decay_m: 8.0,
                benefit_spread_m: 1.2,
                risk_spread_m: 0.35,
                r_s: 1.0,
                r_d: 4.0,
                desired_speed: 27.0,
            },
            aggressive: StyleParams {
                benefit_amplitude: 1.2,
                risk_amplitude: 1.3,
                benefit_decay_m: 155.0,
                risk_decay_m: 10.0,
                benefit_spread_m: 1.2,
                risk_spread_m: 0.4,
                r_s: 0.5,
                r_d: 2.0,
                desired_speed: 33.0,
            },
            cooperative: StyleParams {
                benefit_amplitude: 1.0,
                risk_amplitude: 1.0,
                benefit_decay_m: 155.0,
                risk_decay_m: 8.0,
                benefit_spread_m: 1.2,
                risk_spread_m: 0.35,
                r_s: 0.8,
                r_d: 3.0,
                desired_speed: 30.0,
            },
            continuous: ContinuousMap::default(),
            unknown_desired_speed: UnknownDesiredSpeed::Observed,
        }
    }
}

impl StyleTable {
    /// Parameters of a style.
    pub fn get(&self, style: StyleCode) -> &StyleParams {
        match style {
            StyleCode::Conservative => &self.conservative,
            StyleCode::Aggressive => &self.aggressive,
            StyleCode::Cooperative => &self.cooperative,
        }
    }

    /// Checks ranges; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for style in StyleCode::ALL {
            let p = self.get(style);
            let keys: [&'static str; 9] = match style {
                StyleCode::Conservative => [
                    "styles.conservative.benefit_amplitude",
                    "styles.conservative.risk_amplitude",
                    "styles.conservative.benefit_decay_m",
                    "styles.conservative.risk_decay_m",
                    "styles.conservative.benefit_spread_m",
                    "styles.conservative.risk_spread_m",
                    "styles.conservative.r_s",
                    "styles.conservative.r_d",
                    "styles.conservative.desired_speed",
                ],
                StyleCode::Aggressive => [
                    "styles.aggressive.benefit_amplitude",
                    "styles.aggressive.risk_amplitude",
                    "styles.aggressive.benefit_decay_m",
                    "styles.aggressive.risk_decay_m",
                    "styles.aggressive.benefit_spread_m",
                    "styles.aggressive.risk_spread_m",
                    "styles.aggressive.r_s",
                    "styles.aggressive.r_d",
                    "styles.aggressive.desired_speed",
                ],
                StyleCode::Cooperative => [
                    "styles.cooperative.benefit_amplitude",
                    "styles.cooperative.risk_amplitude",
                    "styles.cooperative.benefit_decay_m",
                    "styles.cooperative.risk_decay_m",
                    "styles.cooperative.benefit_spread_m",
                    "styles.cooperative.risk_spread_m",
                    "styles.cooperative.r_s",
                    "styles.cooperative.r_d",
                    "styles.cooperative.desired_speed",
                ],
            };
            range!(p.benefit_amplitude, 0, 100, keys[0])?;
            range!(p.risk_amplitude, 0, 100, keys[1])?;
            range!(p.benefit_decay_m, 1, 2000, keys[2])?;
            range!(p.risk_decay_m, 0.5, 200, keys[3])?;
            range!(p.benefit_spread_m, 0.05, 20, keys[4])?;
            range!(p.risk_spread_m, 0.05, 20, keys[5])?;
            range!(p.r_s, 1e-3, 1e3, keys[6])?;
            range!(p.r_d, 1e-3, 1e3, keys[7])?;
            range!(p.desired_speed, 1, 70, keys[8])?;
        }
        let c = &self.continuous;
        range!(c.seek_gain, 0, 10, "styles.continuous.seek_gain")?;
        range!(c.emit_gain, 0, 10, "styles.continuous.emit_gain")?;
        range!(c.avoid_gain, 0, 10, "styles.continuous.avoid_gain")?;
        range!(c.max_reaction_s, 0, 5, "styles.continuous.max_reaction_s")?;
        range!(c.social_gain, 0, 10, "styles.continuous.social_gain")?;
        Ok(())
    }
}
