//! Each force kind's exact Jacobian (`JacobianMode::Exact`) against central finite
//! differences of its `apply`: gravity, constant forces, drag, springs (damped and undamped),
//! penalty forces to a line and a plane, wind, radial fields and mouse springs.

use crate::{check_exact, config, spring_strategy, targets, unit_vec3, vec3_in, N};
use particled::sim::force::{
    ConstantForce, Drag, Force, Gravity, MouseSpring, Penalty, PenaltyShape, Radial, Wind,
};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn gravity_jacobian_is_zero(c in config(), g in vec3_in(-10.0, 10.0)) {
        let (jx, jv) = check_exact(&Force::Gravity(Gravity { g }), &c)?;
        prop_assert_eq!((jx, jv), (0.0, 0.0));
    }

    #[test]
    fn constant_force_jacobian_is_zero(c in config(), f in vec3_in(-10.0, 10.0)) {
        let force = Force::Constant(ConstantForce { particles: vec![0, 2], force: f });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert_eq!((jx, jv), (0.0, 0.0));
    }

    #[test]
    fn drag_jacobian_matches_finite_differences(c in config(), kd in 0.1f64..10.0, t in targets()) {
        let (_, jv) = check_exact(&Force::Drag(Drag { kd, targets: t }), &c)?;
        prop_assert!(jv > 0.0);
    }

    #[test]
    fn spring_jacobian_matches_finite_differences((c, s) in spring_strategy()) {
        let (jx, jv) = check_exact(&Force::Springs(s), &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    #[test]
    fn undamped_spring_jacobian_matches_finite_differences((c, mut s) in spring_strategy()) {
        s.kd = 0.0;
        let (jx, jv) = check_exact(&Force::Springs(s), &c)?;
        prop_assert!(jx > 0.0);
        prop_assert_eq!(jv, 0.0);
    }

    #[test]
    fn penalty_line_jacobian_matches_finite_differences(
        c in config(), k in 1.0f64..1000.0, kd in 0.1f64..10.0,
        point in vec3_in(-1.0, 1.0), direction in unit_vec3(), t in targets(),
    ) {
        let force = Force::Penalty(Penalty {
            k, kd, shape: PenaltyShape::Line { point, direction }, targets: t,
        });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    #[test]
    fn penalty_plane_jacobian_matches_finite_differences(
        c in config(), k in 1.0f64..1000.0, kd in 0.1f64..10.0,
        point in vec3_in(-1.0, 1.0), normal in unit_vec3(), t in targets(),
    ) {
        let force = Force::Penalty(Penalty {
            k, kd, shape: PenaltyShape::Plane { point, normal }, targets: t,
        });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }

    #[test]
    fn wind_jacobian_matches_finite_differences(
        c in config(), k in 0.1f64..10.0, velocity in vec3_in(-5.0, 5.0),
        gust in vec3_in(-5.0, 5.0), frequency in 0.0f64..3.0, t in targets(),
    ) {
        let force = Force::Wind(Wind { k, velocity, gust, frequency, targets: t });
        let (_, jv) = check_exact(&force, &c)?;
        prop_assert!(jv > 0.0);
    }

    #[test]
    fn radial_jacobian_matches_finite_differences(
        c in config(), center in vec3_in(-1.0, 1.0), axis in unit_vec3(),
        attract in -5.0f64..5.0, swirl in -5.0f64..5.0, softening in 0.1f64..1.0, t in targets(),
    ) {
        let force = Force::Radial(Radial { center, axis, attract, swirl, softening, targets: t });
        let (jx, _) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0);
    }

    #[test]
    fn mouse_spring_jacobian_matches_finite_differences(
        c in config(), particle in 0u32..N as u32, target in vec3_in(-1.0, 1.0),
        stiffness in 1.0f64..100.0, damping_ratio in 0.1f64..2.0,
    ) {
        let force = Force::MouseSpring(MouseSpring { particle, target, stiffness, damping_ratio });
        let (jx, jv) = check_exact(&force, &c)?;
        prop_assert!(jx > 0.0 && jv > 0.0);
    }
}
