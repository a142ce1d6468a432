//! Frenet dynamics (eq. 1-5): a triple integrator per axis, driven by jerk.
//!
//! `x = [s, d, s', d', s'', d'']`, `u = [jerk_s, jerk_d]`, `x_{k+1} = A x_k + B u_k (+ w_k)`
//! with the paper's exact `A` and `B` ([`matrix_a`], [`matrix_b`]). The planner uses the
//! noise-free (expected) dynamics (C2); the simulator adds `w_k ~ N(0, Q)` with
//! [`noise_gain`]. The paper bounds only the input ([`InputBounds`]); the soft state limits
//! of C1 are [`StateLimits`], penalised in the cost (see `control`).

use crate::config::{DynamicsConfig, RoadConfig};
use nalgebra::{SMatrix, SVector};

/// State vector `[s, d, s', d', s'', d'']` of eq. 1 as the optimiser's numeric array
/// (gradients and Hessian diagonals share its layout); index it with [`S`], [`D`], [`VS`],
/// [`VD`], [`AS`], [`AD`]. A vehicle's state with named parts is a [`FrenetState`].
pub type State = [f32; 6];

/// One vehicle's Frenet state (eq. 1) with named parts: position along the road and
/// across it (positive to the left), their speeds and accelerations. The wire and the
/// optimiser carry it as the array [`State`]; this is the readable form at the edges.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrenetState {
    /// s, m (the body's centre along the reference line).
    pub s: f32,
    /// d, m (the body's centre, positive to the left).
    pub d: f32,
    /// s', m/s.
    pub vs: f32,
    /// d', m/s.
    pub vd: f32,
    /// s'', m/s^2.
    pub acc_s: f32,
    /// d'', m/s^2.
    pub acc_d: f32,
}

impl FrenetState {
    /// The state of a vehicle on the wire, with named parts (here, not in `wire`, so that
    /// the wire types stay below the dynamics in the core's stack).
    pub const fn of(v: &crate::wire::WireVehicle) -> Self {
        Self::from_array(v.state)
    }

    /// From the array `[s, d, s', d', s'', d'']`.
    pub const fn from_array(x: State) -> Self {
        Self {
            s: x[S],
            d: x[D],
            vs: x[VS],
            vd: x[VD],
            acc_s: x[AS],
            acc_d: x[AD],
        }
    }

    /// As the array `[s, d, s', d', s'', d'']`.
    pub const fn to_array(self) -> State {
        [self.s, self.d, self.vs, self.vd, self.acc_s, self.acc_d]
    }

    /// The state mirrored left/right (d, d', d'' negated).
    pub fn mirrored(self) -> Self {
        Self {
            d: -self.d,
            vd: -self.vd,
            acc_d: -self.acc_d,
            ..self
        }
    }
}

impl From<State> for FrenetState {
    fn from(x: State) -> Self {
        Self::from_array(x)
    }
}

impl From<FrenetState> for State {
    fn from(x: FrenetState) -> Self {
        x.to_array()
    }
}
/// Input vector `[jerk_s, jerk_d]`.
pub type Input = [f32; 2];

/// Index of s in [`State`].
pub const S: usize = 0;
/// Index of d.
pub const D: usize = 1;
/// Index of s'.
pub const VS: usize = 2;
/// Index of d'.
pub const VD: usize = 3;
/// Index of s''.
pub const AS: usize = 4;
/// Index of d''.
pub const AD: usize = 5;

/// The paper's `A` (eq. 4) for step `dt`.
pub fn matrix_a(dt: f32) -> SMatrix<f32, 6, 6> {
    let h = 0.5 * dt * dt;
    #[rustfmt::skip]
    let a = SMatrix::<f32, 6, 6>::from_row_slice(&[
        1.0, 0.0, dt,  0.0, h,   0.0,
        0.0, 1.0, 0.0, dt,  0.0, h,
        0.0, 0.0, 1.0, 0.0, dt,  0.0,
        0.0, 0.0, 0.0, 1.0, 0.0, dt,
        0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ]);
    a
}

/// The paper's `B` (eq. 4) for step `dt`.
pub fn matrix_b(dt: f32) -> SMatrix<f32, 6, 2> {
    let c = dt * dt * dt / 6.0;
    let h = 0.5 * dt * dt;
    #[rustfmt::skip]
    let b = SMatrix::<f32, 6, 2>::from_row_slice(&[
        c,   0.0,
        0.0, c,
        h,   0.0,
        0.0, h,
        dt,  0.0,
        0.0, dt,
    ]);
    b
}

/// The paper's process-noise covariance `Q` (eq. 5) for `sigma_w` and `dt`.
pub fn matrix_q(sigma_w: f32, dt: f32) -> SMatrix<f32, 6, 6> {
    let g = noise_gain(dt);
    let mut q = SMatrix::<f32, 6, 6>::zeros();
    for axis in 0..2 {
        for i in 0..3 {
            for j in 0..3 {
                q[(axis + 2 * i, axis + 2 * j)] = sigma_w * sigma_w * g[i] * g[j];
            }
        }
    }
    q
}

/// `Q = sigma_w^2 g g'` per axis with `g = [dt^2/2, dt, 1]` on `(pos, vel, acc)`: one
/// standard normal per axis times `sigma_w * g` samples `w_k ~ N(0, Q)` exactly (C2).
pub fn noise_gain(dt: f32) -> [f32; 3] {
    [0.5 * dt * dt, dt, 1.0]
}

/// One step of `x_{k+1} = A x_k + B u_k`, written out (the hot path; equal to the matrix
/// form, see the tests).
#[inline]
pub fn step(x: &State, u: &Input, dt: f32) -> State {
    let h = 0.5 * dt * dt;
    let c = h * dt * (1.0 / 3.0);
    [
        x[S] + dt * x[VS] + h * x[AS] + c * u[0],
        x[D] + dt * x[VD] + h * x[AD] + c * u[1],
        x[VS] + dt * x[AS] + h * u[0],
        x[VD] + dt * x[AD] + h * u[1],
        x[AS] + dt * u[0],
        x[AD] + dt * u[1],
    ]
}

/// One step of the vehicle as it moves: [`step`], then a vehicle does not roll backwards
/// (a speed below zero is set to zero with no deceleration left; the brakes hold it). The
/// plant of the simulator and the standstill of every stopping law.
#[inline]
pub fn step_held(x: &State, u: &Input, dt: f32) -> State {
    let mut y = step(x, u, dt);
    if y[VS] < 0.0 {
        y[VS] = 0.0;
        y[AS] = y[AS].max(0.0);
    }
    y
}

/// Propagates `x` by `tau` seconds (any real `tau >= 0`) with zero jerk.
pub fn coast(x: &State, tau: f32) -> State {
    let h = 0.5 * tau * tau;
    [
        x[S] + tau * x[VS] + h * x[AS],
        x[D] + tau * x[VD] + h * x[AD],
        x[VS] + tau * x[AS],
        x[VD] + tau * x[AD],
        x[AS],
        x[AD],
    ]
}

/// The input box of eq. 2: |jerk_s| <= a_max, |jerk_d| <= omega_max.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputBounds {
    /// Bound on |jerk_s|, m/s^3.
    pub jerk_s: f32,
    /// Bound on |jerk_d|, m/s^3.
    pub jerk_d: f32,
}

impl InputBounds {
    /// From the dynamics configuration.
    pub fn from_config(c: &DynamicsConfig) -> Self {
        Self {
            jerk_s: c.jerk_s_max,
            jerk_d: c.jerk_d_max,
        }
    }
    /// Projection on the box; NaN maps to 0.
    #[inline]
    pub fn project(&self, u: Input) -> Input {
        let p = |x: f32, b: f32| if x.is_nan() { 0.0 } else { x.clamp(-b, b) };
        [p(u[0], self.jerk_s), p(u[1], self.jerk_d)]
    }
    /// Whether `u` lies in the box.
    pub fn contains(&self, u: &Input) -> bool {
        u[0].abs() <= self.jerk_s && u[1].abs() <= self.jerk_d
    }
}

/// A vehicle's body: its length along its heading and its width, m (C24). Every
/// vehicle's, the host's too, comes from the wire (`WireVehicle::length`, `width`); 0
/// there is the configuration's car (`dynamics.car_length`, `car_width`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Body {
    /// Length, m.
    pub length: f32,
    /// Width, m.
    pub width: f32,
}

impl Body {
    /// The configuration's car.
    pub const fn of_config(c: &DynamicsConfig) -> Self {
        Self {
            length: c.car_length,
            width: c.car_width,
        }
    }

    /// Half length and half width, m.
    pub fn half(&self) -> (f32, f32) {
        (0.5 * self.length, 0.5 * self.width)
    }
}

/// Soft state limits of C1, penalised quadratically in the cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateLimits {
    /// 0 <= s' <= v_max.
    pub v_max: f32,
    /// s'' >= -a_brake.
    pub a_brake: f32,
    /// s'' <= a_acc.
    pub a_acc: f32,
    /// |d''| <= a_lat.
    pub a_lat: f32,
    /// |d'| <= s' tan(psi_max).
    pub tan_psi: f32,
    /// The body stays on the road: |d| <= d_edge (road half width - half the body's
    /// width; the configuration's car, [`Self::for_body`] for another).
    pub d_edge: f32,
}

impl StateLimits {
    /// From the configuration.
    pub fn from_config(c: &DynamicsConfig, road: &RoadConfig) -> Self {
        Self {
            v_max: c.v_max,
            a_brake: c.a_brake,
            a_acc: c.a_acc,
            a_lat: c.a_lat,
            tan_psi: libm::tanf(c.psi_max_deg.to_radians()),
            d_edge: road.half_width() - 0.5 * c.car_width,
        }
    }

    /// The same limits for a vehicle of width `body.width` on `road` (C24).
    pub fn for_body(&self, body: &Body, road: &RoadConfig) -> Self {
        Self {
            d_edge: road.half_width() - 0.5 * body.width,
            ..*self
        }
    }

    /// Squared violation of the road edges by the body, and its derivative along d.
    pub fn edge_penalty(&self, x: &State) -> (f32, f32) {
        let v = x[D].abs() - self.d_edge;
        if v > 0.0 {
            (v * v, 2.0 * v * x[D].signum())
        } else {
            (0.0, 0.0)
        }
    }

    /// Sum of squared violations of the speed, acceleration and heading limits and its
    /// gradient with respect to the state (the road edges: [`Self::edge_penalty`]).
    pub fn penalty(&self, x: &State) -> (f32, State) {
        let mut p = 0.0;
        let mut g = [0.0f32; 6];
        let mut hinge = |viol: f32, idx: usize, sign: f32, g: &mut State| {
            if viol > 0.0 {
                p += viol * viol;
                g[idx] += 2.0 * viol * sign;
            }
        };
        hinge(-x[VS], VS, -1.0, &mut g);
        hinge(x[VS] - self.v_max, VS, 1.0, &mut g);
        hinge(-self.a_brake - x[AS], AS, -1.0, &mut g);
        hinge(x[AS] - self.a_acc, AS, 1.0, &mut g);
        hinge(x[AD] - self.a_lat, AD, 1.0, &mut g);
        hinge(-self.a_lat - x[AD], AD, -1.0, &mut g);
        // |d'| <= s' tan(psi): a smooth-enough hinge on |d'| - tan(psi) s'.
        let side = x[VD].abs() - self.tan_psi * x[VS].max(0.0);
        if side > 0.0 {
            p += side * side;
            g[VD] += 2.0 * side * x[VD].signum();
            if x[VS] > 0.0 {
                g[VS] -= 2.0 * side * self.tan_psi;
            }
        }
        (p, g)
    }
}

/// `A x + B u` through nalgebra (the reference the fast [`step`] is tested against).
pub fn step_matrix(x: &State, u: &Input, dt: f32) -> State {
    let xv = SVector::<f32, 6>::from_column_slice(x);
    let uv = SVector::<f32, 2>::from_column_slice(u);
    let y = matrix_a(dt) * xv + matrix_b(dt) * uv;
    [y[0], y[1], y[2], y[3], y[4], y[5]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrices_are_the_papers() {
        let dt = 0.1f32;
        let a = matrix_a(dt);
        let b = matrix_b(dt);
        // eq. 4, entry by entry
        for i in 0..6 {
            assert_eq!(a[(i, i)], 1.0);
        }
        assert_eq!(a[(0, 2)], dt);
        assert_eq!(a[(1, 3)], dt);
        assert_eq!(a[(0, 4)], dt * dt / 2.0);
        assert_eq!(a[(1, 5)], dt * dt / 2.0);
        assert_eq!(a[(2, 4)], dt);
        assert_eq!(a[(3, 5)], dt);
        let nonzero_a = a.iter().filter(|v| **v != 0.0).count();
        assert_eq!(nonzero_a, 6 + 6);
        assert_eq!(b[(0, 0)], dt * dt * dt / 6.0);
        assert_eq!(b[(1, 1)], dt * dt * dt / 6.0);
        assert_eq!(b[(2, 0)], dt * dt / 2.0);
        assert_eq!(b[(3, 1)], dt * dt / 2.0);
        assert_eq!(b[(4, 0)], dt);
        assert_eq!(b[(5, 1)], dt);
        assert_eq!(b.iter().filter(|v| **v != 0.0).count(), 6);
        // eq. 5
        let q = matrix_q(0.05, dt);
        let s2 = 0.05f32 * 0.05;
        assert!((q[(0, 0)] - s2 * dt.powi(4) / 4.0).abs() < 1e-12);
        assert!((q[(0, 2)] - s2 * dt.powi(3) / 2.0).abs() < 1e-12);
        assert!((q[(0, 4)] - s2 * dt * dt / 2.0).abs() < 1e-12);
        assert!((q[(2, 2)] - s2 * dt * dt).abs() < 1e-12);
        assert!((q[(2, 4)] - s2 * dt).abs() < 1e-12);
        assert!((q[(4, 4)] - s2).abs() < 1e-12);
        assert_eq!(q[(0, 1)], 0.0);
    }

    #[test]
    fn fast_step_equals_matrix_form() {
        let x = [200.0, 0.3, 22.0, -0.4, 0.5, 0.1];
        for u in [[0.0, 0.0], [3.0, -1.0], [-2.5, 0.7]] {
            let a = step(&x, &u, 0.1);
            let b = step_matrix(&x, &u, 0.1);
            for i in 0..6 {
                assert!(
                    (a[i] - b[i]).abs() <= 1e-5 * (1.0 + b[i].abs()),
                    "{i}: {} vs {}",
                    a[i],
                    b[i]
                );
            }
        }
        let c = coast(&x, 0.1);
        let d = step(&x, &[0.0, 0.0], 0.1);
        for i in 0..6 {
            assert!((c[i] - d[i]).abs() < 1e-5);
        }
    }

    #[test]
    fn projection_holds_the_box() {
        let b = InputBounds {
            jerk_s: 3.0,
            jerk_d: 1.0,
        };
        for u in [
            [10.0, -10.0],
            [f32::NAN, 0.5],
            [f32::INFINITY, f32::NEG_INFINITY],
        ] {
            let p = b.project(u);
            assert!(b.contains(&p));
        }
    }

    #[test]
    fn limit_penalty_gradient_matches_differences() {
        let l = StateLimits::from_config(&DynamicsConfig::default(), &RoadConfig::default());
        let x = [0.0, 4.9, 41.0, 8.0, -7.0, 2.5];
        let (e, ge) = l.edge_penalty(&x);
        assert!(e > 0.0 && ge > 0.0);
        let (p, g) = l.penalty(&x);
        assert!(p > 0.0);
        for i in 0..6 {
            let mut xp = x;
            let mut xm = x;
            xp[i] += 1e-3;
            xm[i] -= 1e-3;
            let fd = (l.penalty(&xp).0 - l.penalty(&xm).0) / 2e-3;
            assert!(
                (fd - g[i]).abs() < 1e-2 * (1.0 + fd.abs()),
                "{i}: {fd} vs {}",
                g[i]
            );
        }
    }
}
