//! Point-plane collisions: detection and response with restitution, Coulomb friction (static
//! and dynamic) and resting contact.

use super::params::{Param, ParamError, Value};
use super::Vec3;

/// A one-sided plane through `point` with unit normal `normal`; particles live on the side
/// the normal points to.
#[derive(Clone, Debug)]
pub struct Plane {
    pub point: Vec3,
    pub normal: Vec3,
    /// Coefficient of restitution kr in [0, 1]: v' = v_T - kr v_N.
    pub restitution: f64,
    /// Coulomb friction coefficient mu: the contact's tangential impulse is at most mu times
    /// its normal impulse (a particle in resting contact whose tangential velocity that can
    /// cancel sticks; otherwise it loses that much of it).
    pub friction: f64,
    /// Approach speed (m/s) below which a contact always counts as resting, on top of the
    /// speed the particle gained during the step.
    pub rest_speed: f64,
}

/// What one collision pass did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Contacts {
    /// Contacts that reversed the normal velocity (bounces).
    pub bounces: u32,
    /// Contacts treated as resting (normal velocity removed, no bounce).
    pub resting: u32,
    /// Particles found inside the plane but already leaving, only pushed back out.
    pub pushed: u32,
}

impl Contacts {
    /// Whether the pass changed the state at all.
    pub fn edited(&self) -> bool {
        self.bounces + self.resting + self.pushed > 0
    }
}

impl Plane {
    /// Detects and resolves the contact of one particle. `x_before` and `v_before` are its
    /// position and velocity at the start of the step: a particle whose approach speed is no
    /// more than what the step itself gave it (about twice the step's normal velocity change)
    /// is resting, not bouncing, which is what keeps a particle lying on a floor from
    /// jittering.
    ///
    /// Friction (Coulomb, coefficient mu) acts through the contact's normal impulse per unit
    /// mass j, the normal velocity it removes: for a resting contact the approach speed the
    /// step ended with, which for a particle lying on the plane is the normal force's impulse
    /// over the step; for a bounce the normal velocity change. A resting particle whose
    /// tangential velocity after the step is at most mu j sticks (static friction): its
    /// tangential velocity is cancelled and its position put back along the plane to where
    /// the step started, so what the step moved it along the plane (on an incline of angle
    /// a, h^2 g sin a / 2 with rk4, twice that with symplectic Euler) is undone and it stays
    /// exactly in place.
    /// Otherwise, and at every bounce, mu j is taken off the tangential speed (dynamic
    /// friction), never reversing it. Neither adds energy: a stuck particle ends with no
    /// velocity where it started along the plane, and a slipping one only loses speed.
    ///
    /// A bounce reflects the smaller of the start- and end-of-step approach speeds. The
    /// end-of-step speed includes what the particle gained after it crossed the plane;
    /// reflecting that put energy back in at every bounce, enough at low speed to cancel the
    /// restitution loss (with kr = 0.8 and h = 1 ms, RK4 and midpoint micro-bounced forever
    /// at about 4 cm/s, above the resting threshold). The true crossing speed lies between
    /// the two (for a normal acceleration of one sign over the step), so the smaller one
    /// does not add energy.
    #[inline]
    pub fn resolve(
        &self,
        x: &mut Vec3,
        v: &mut Vec3,
        (x_before, v_before): (&Vec3, &Vec3),
        contacts: &mut Contacts,
    ) {
        let n = self.normal;
        let d = (*x - self.point).dot(&n);
        let vn = v.dot(&n);
        if d >= CONTACT_EPS {
            return;
        }
        if vn >= 0.0 {
            // Inside but already leaving: only push it back out.
            if d < 0.0 {
                *x -= d * n;
                contacts.pushed += 1;
            }
            return;
        }
        let gained = (-(*v - *v_before).dot(&n)).max(0.0);
        let resting = -vn <= 2.0 * gained + self.rest_speed;
        let approach = (-vn).min(-v_before.dot(&n));
        let mut v_tangent = *v - vn * n;
        let dvn = if resting {
            contacts.resting += 1;
            if d < 0.0 {
                *x -= d * n;
            }
            -vn
        } else {
            contacts.bounces += 1;
            // Mirror the penetration, scaled by kr, as if it had bounced at the plane.
            if d < 0.0 {
                *x -= (1.0 + self.restitution) * d * n;
            }
            -vn + self.restitution * approach
        };
        if self.friction > 0.0 {
            let vt = v_tangent.norm();
            let cancel = self.friction * dvn;
            if resting && vt <= cancel {
                // Static friction: stuck where the step started, along the plane.
                v_tangent = Vec3::zeros();
                let moved = *x - x_before;
                *x -= moved - moved.dot(&n) * n;
            } else if vt > 0.0 {
                let lose = cancel.min(vt);
                v_tangent *= 1.0 - lose / vt;
            }
        }
        *v = if resting {
            v_tangent
        } else {
            v_tangent + (self.restitution * approach) * n
        };
    }

    pub fn params(&self, prefix: &str, out: &mut Vec<Param>) {
        out.push(
            Param::float(
                format!("{prefix}.restitution"),
                self.restitution,
                "coefficient of restitution kr: v' = v_T - kr v_N",
            )
            .at_least(0.0)
            .at_most(1.0),
        );
        out.push(
            Param::float(
                format!("{prefix}.friction"),
                self.friction,
                "Coulomb friction coefficient",
            )
            .at_least(0.0),
        );
        out.push(
            Param::float(
                format!("{prefix}.rest_speed"),
                self.rest_speed,
                "approach speed (m/s) below which contact is resting",
            )
            .at_least(0.0),
        );
    }

    pub fn set(&mut self, field: &str, value: &Value) -> Result<(), ParamError> {
        match field {
            "restitution" => self.restitution = value.as_f64(),
            "friction" => self.friction = value.as_f64(),
            "rest_speed" => self.rest_speed = value.as_f64(),
            _ => {
                return Err(ParamError::NotFound {
                    name: field.to_string(),
                })
            }
        }
        Ok(())
    }
}

/// Within this distance of the plane a particle heading in is in contact.
pub const CONTACT_EPS: f64 = 1e-9;

#[cfg(test)]
mod tests {
    use super::*;

    fn floor(kr: f64, mu: f64) -> Plane {
        Plane {
            point: Vec3::zeros(),
            normal: Vec3::y(),
            restitution: kr,
            friction: mu,
            rest_speed: 1e-6,
        }
    }

    #[test]
    fn bounce_reverses_normal_velocity_scaled_by_restitution() {
        let p = floor(0.5, 0.0);
        let mut x = Vec3::new(0.0, -0.01, 0.0);
        let mut v = Vec3::new(1.0, -4.0, 0.0);
        let mut c = Contacts::default();
        let x0 = Vec3::new(0.0, 0.003, 0.0);
        p.resolve(&mut x, &mut v, (&x0, &Vec3::new(1.0, -3.9, 0.0)), &mut c);
        assert_eq!(c.bounces, 1);
        // Reflects the start-of-step approach speed 3.9, the smaller of 3.9 and 4.
        assert_eq!(v, Vec3::new(1.0, 1.95, 0.0));
        assert!((x.y - 0.005).abs() < 1e-15);
    }

    #[test]
    fn slow_approach_is_resting_contact_on_the_plane() {
        let p = floor(0.8, 0.0);
        let mut x = Vec3::new(0.0, -1e-4, 0.0);
        let mut v = Vec3::new(0.3, -0.16, 0.0);
        let mut c = Contacts::default();
        let x0 = Vec3::new(0.0, 0.0, 0.0);
        p.resolve(&mut x, &mut v, (&x0, &Vec3::new(0.3, 0.0, 0.0)), &mut c);
        assert_eq!(c.resting, 1);
        assert_eq!(x.y, 0.0);
        assert_eq!(v, Vec3::new(0.3, 0.0, 0.0));
    }

    #[test]
    fn friction_never_reverses_tangential_motion() {
        let p = floor(0.0, 10.0);
        let mut x = Vec3::new(0.0, -1e-3, 0.0);
        let mut v = Vec3::new(0.5, -3.0, 0.0);
        let mut c = Contacts::default();
        let x0 = Vec3::new(0.0, 0.002, 0.0);
        p.resolve(&mut x, &mut v, (&x0, &Vec3::new(0.5, -2.9, 0.0)), &mut c);
        assert_eq!(v, Vec3::zeros());
    }

    /// Static friction: a particle lying on the plane that the step gave a tangential
    /// velocity of at most mu times the normal velocity it also gave it sticks: no velocity,
    /// and back where it started along the plane (on the plane, not below it). Just past
    /// that, it slips, keeping its position and losing exactly mu j of its tangential speed.
    #[test]
    fn static_friction_sticks_where_the_step_started_and_dynamic_friction_slows() {
        let p = floor(0.0, 0.5);
        let x0 = Vec3::new(0.25, 0.0, -0.5);
        let v0 = Vec3::zeros();
        // The step's normal velocity change is 0.1 (mu j = 0.05), its tangential 0.0495.
        let (vt, vn) = (Vec3::new(0.0297, 0.0, 0.0396), -0.1);
        let mut x = x0 + 0.01 * vt + Vec3::new(0.0, 0.01 * vn, 0.0);
        let mut v = vt + Vec3::new(0.0, vn, 0.0);
        let mut c = Contacts::default();
        p.resolve(&mut x, &mut v, (&x0, &v0), &mut c);
        assert_eq!(c.resting, 1);
        assert_eq!(v, Vec3::zeros());
        assert!((x - x0).norm() < 1e-15, "{x:?}");
        // A tangential velocity 1 % above what mu j cancels slips.
        let vt = Vec3::new(0.0303, 0.0, 0.0404);
        let moved = x0 + 0.01 * vt + Vec3::new(0.0, 0.01 * vn, 0.0);
        let mut x = moved;
        let mut v = vt + Vec3::new(0.0, vn, 0.0);
        p.resolve(&mut x, &mut v, (&x0, &v0), &mut c);
        assert_eq!(c.resting, 2);
        assert_eq!((x.x, x.y, x.z), (moved.x, 0.0, moved.z));
        assert!((v.norm() - (vt.norm() - 0.05)).abs() < 1e-15, "{v:?}");
        assert!((v.normalize() - vt.normalize()).norm() < 1e-15);
    }
}
