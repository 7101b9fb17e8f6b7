//! How a scene looks in a 3D viewer: what of it is drawn and in which colour, worked out once
//! from the recorded scene, so that the writer thread only has to put a state's positions into
//! it. Particles are spheres (pinned ones in another colour), springs and rods are line lists
//! between their particles, plane colliders are thin boxes, and the lines, circles and planes
//! that constraints (`on_line`, `on_circle`, `on_plane`) and penalty forces hold particles to
//! are drawn as wires and translucent boxes.
//!
//! Colours are from the Okabe-Ito palette, which readers with any common colour-vision
//! deficiency tell apart.

use serde::Serialize;

use crate::sim::constraint::Constraint;
use crate::sim::force::{Force, PenaltyShape};
use crate::sim::{Scene, Vec3};

/// A colour, every component in [0, 1] (`foxglove.Color`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rgba {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

const fn okabe_ito(r: u8, g: u8, b: u8, a: f64) -> Rgba {
    Rgba {
        r: r as f64 / 255.0,
        g: g as f64 / 255.0,
        b: b as f64 / 255.0,
        a,
    }
}

/// Free particles: blue.
pub const PARTICLE: Rgba = okabe_ito(0, 114, 178, 1.0);
/// Pinned particles: vermillion.
pub const PINNED: Rgba = okabe_ito(213, 94, 0, 1.0);
/// Springs: orange.
pub const SPRING: Rgba = okabe_ito(230, 159, 0, 1.0);
/// Rods and distance constraints: bluish green.
pub const ROD: Rgba = okabe_ito(0, 158, 115, 1.0);
/// Plane colliders: sky blue, translucent.
pub const COLLIDER: Rgba = okabe_ito(86, 180, 233, 0.35);
/// Constraint wires: reddish purple (the planes of `on_plane` translucent).
pub const WIRE: Rgba = okabe_ito(204, 121, 167, 1.0);

/// Sphere radius when the scene has no links to size it by (m).
pub const DEFAULT_RADIUS: f64 = 0.05;

/// Line widths in screen pixels.
pub const SPRING_PX: f64 = 2.0;
pub const ROD_PX: f64 = 3.0;
pub const WIRE_PX: f64 = 1.5;

/// Points of the polygon drawn for a circle.
const CIRCLE_POINTS: usize = 64;

/// A box: centre, orientation (unit quaternion `[x, y, z, w]`), size along its own axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slab {
    pub center: [f64; 3],
    pub orientation: [f64; 4],
    pub size: [f64; 3],
    pub color: Rgba,
}

/// A fixed polyline: a segment (`closed: false`, two points) or a closed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Wire {
    pub points: Vec<[f64; 3]>,
    pub closed: bool,
}

/// Everything about the scene's picture that does not move.
#[derive(Debug, Clone, PartialEq)]
pub struct Look {
    /// Sphere radius (m): a quarter of the shortest link's rest length, or [`DEFAULT_RADIUS`].
    pub radius: f64,
    /// Per particle.
    pub pinned: Vec<bool>,
    /// Particle pairs of every spring, in the order of the scene's force objects.
    pub springs: Vec<[u32; 2]>,
    /// Particle pairs of every rod and distance constraint.
    pub rods: Vec<[u32; 2]>,
    /// One per plane collider.
    pub colliders: Vec<Slab>,
    /// The lines and circles particles are held to (by constraints or penalty forces).
    pub wires: Vec<Wire>,
    /// The planes particles are held to.
    pub wire_planes: Vec<Slab>,
}

impl Look {
    /// The look of `scene` as it is built.
    pub fn of(scene: &Scene) -> Look {
        let system = scene.system();
        let x0 = &system.particles.x;
        let mut springs = Vec::new();
        let mut shortest = f64::INFINITY;
        let mut wires = Vec::new();
        let mut wire_planes = Vec::new();
        let plane_color = Rgba { a: 0.25, ..WIRE };
        for named in system.forces() {
            match &named.force {
                Force::Springs(s) => {
                    springs.extend_from_slice(&s.pairs);
                    shortest = s.rest.iter().copied().fold(shortest, positive_min);
                }
                Force::Penalty(p) => match p.shape {
                    PenaltyShape::Line { point, direction } => {
                        wires.push(segment(x0, &point, &direction))
                    }
                    PenaltyShape::Plane { point, normal } => {
                        wire_planes.push(slab(x0, &point, &normal, plane_color))
                    }
                },
                _ => {}
            }
        }
        let mut rods = Vec::new();
        for named in system.constraints().list() {
            match &named.constraint {
                Constraint::Rods(r) => {
                    rods.extend_from_slice(&r.pairs);
                    shortest = r.lengths.iter().copied().fold(shortest, positive_min);
                }
                Constraint::Distance(d) => {
                    rods.push(d.particles);
                    shortest = positive_min(shortest, d.length);
                }
                Constraint::OnLine(l) => wires.push(segment(x0, &l.point, &l.direction)),
                Constraint::OnCircle(c) => wires.push(circle(&c.center, &c.normal, c.radius)),
                Constraint::OnPlane(p) => {
                    wire_planes.push(slab(x0, &p.point, &p.normal, plane_color))
                }
                Constraint::ToPoint(_) => {}
            }
        }
        let radius = if shortest.is_finite() {
            0.25 * shortest
        } else {
            DEFAULT_RADIUS
        };
        let colliders = system
            .planes
            .iter()
            .map(|p| slab(x0, &p.plane.point, &p.plane.normal, COLLIDER))
            .collect();
        Look {
            radius,
            pinned: system.particles.pinned.clone(),
            springs,
            rods,
            colliders,
            wires,
            wire_planes,
        }
    }
}

fn positive_min(a: f64, b: f64) -> f64 {
    if b > 0.0 && b < a {
        b
    } else {
        a
    }
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// The side of the square drawn for an infinite plane through `point` with unit `normal`:
/// three times the farthest particle's distance from it in the plane (without a normal, in
/// space), at least 2 m.
fn plane_side(x0: &[Vec3], point: &Vec3, normal: Option<&Vec3>) -> f64 {
    let spread = x0
        .iter()
        .map(|x| {
            let d = x - point;
            match normal {
                Some(n) => (d - n * n.dot(&d)).norm(),
                None => d.norm(),
            }
        })
        .fold(0.0, f64::max);
    (3.0 * spread).max(2.0)
}

/// A thin box whose top face lies on the plane through `point` with unit `normal`, centred
/// under the particles' centroid.
fn slab(x0: &[Vec3], point: &Vec3, normal: &Vec3, color: Rgba) -> Slab {
    let n = normal.normalize();
    let centroid = if x0.is_empty() {
        *point
    } else {
        x0.iter().sum::<Vec3>() / x0.len() as f64
    };
    let on_plane = centroid - n * n.dot(&(centroid - point));
    let side = plane_side(x0, &on_plane, Some(&n));
    let thickness = side / 200.0;
    Slab {
        center: arr(&(on_plane - n * (0.5 * thickness))),
        orientation: z_onto(&n),
        size: [side, side, thickness],
        color,
    }
}

/// The rotation taking +z onto the unit vector `n`, as `[x, y, z, w]`.
fn z_onto(n: &Vec3) -> [f64; 4] {
    let w = 1.0 + n.z;
    if w < 1e-12 {
        // n = -z: half a turn about x.
        return [1.0, 0.0, 0.0, 0.0];
    }
    // (w, z × n), normalized.
    let q = [-n.y, n.x, 0.0, w];
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / norm)
}

/// A stretch of the line through `point` along `direction`, centred on `point`: five times
/// as long as a plane's side, at least 10 m, room for a particle dragged along it.
fn segment(x0: &[Vec3], point: &Vec3, direction: &Vec3) -> Wire {
    let half = 0.5 * (5.0 * plane_side(x0, point, None)).max(10.0);
    let d = direction.normalize();
    Wire {
        points: vec![arr(&(point - d * half)), arr(&(point + d * half))],
        closed: false,
    }
}

fn circle(center: &Vec3, normal: &Vec3, radius: f64) -> Wire {
    let n = normal.normalize();
    let helper = if n.x.abs() < 0.9 {
        Vec3::x()
    } else {
        Vec3::y()
    };
    let u = n.cross(&helper).normalize();
    let w = n.cross(&u);
    let points = (0..CIRCLE_POINTS)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / CIRCLE_POINTS as f64;
            arr(&(center + (u * a.cos() + w * a.sin()) * radius))
        })
        .collect();
    Wire {
        points,
        closed: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rotate(q: [f64; 4], v: Vec3) -> Vec3 {
        let u = Vec3::new(q[0], q[1], q[2]);
        let w = q[3];
        v + 2.0 * u.cross(&(u.cross(&v) + w * v))
    }

    #[test]
    fn a_slab_lies_under_its_plane_with_its_z_axis_along_the_normal() {
        for n in [
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(-1.0, 0.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.0, 0.0, -1.0),
            Vec3::new(1.0, 2.0, -2.0) / 3.0,
        ] {
            let q = z_onto(&n);
            assert!((rotate(q, Vec3::z()) - n).norm() < 1e-12, "{n:?}");
            let point = Vec3::new(0.5, -1.0, 2.0);
            let x0 = [Vec3::new(1.0, 2.0, 3.0), Vec3::new(-1.0, 0.0, 1.0)];
            let s = slab(&x0, &point, &n, COLLIDER);
            let c = Vec3::from(s.center);
            // The top face (centre + n thickness/2) is on the plane.
            let top = c + n * (0.5 * s.size[2]);
            assert!((top - point).dot(&n).abs() < 1e-12, "{n:?}");
            assert!(s.size[0] >= 2.0 && s.size[0] == s.size[1]);
        }
    }

    fn look(text: &str) -> Look {
        Look::of(&Scene::parse(text, "look.toml").expect("scene"))
    }

    #[test]
    fn the_shipped_scenes_show_their_rods_wires_and_pins() {
        // 19 rods of 0.05 m, the top particle pinned.
        let rods = look(include_str!("../../../config/scenes/rod_chain.toml"));
        assert!(rods.springs.is_empty());
        assert_eq!(rods.rods.len(), 19);
        assert_eq!(rods.rods[3], [3, 4]);
        assert!((rods.radius - 0.25 * 0.05).abs() < 1e-15);
        assert_eq!(rods.pinned.iter().filter(|&&p| p).count(), 1);
        assert!(rods.pinned[0]);
        // A penalty force holds the particle to the x axis: a segment along it, through 0.
        let line = look(include_str!("../../../config/scenes/particle_on_line.toml"));
        assert_eq!(line.radius, DEFAULT_RADIUS);
        assert_eq!(line.wires.len(), 1);
        let [a, b] = [line.wires[0].points[0], line.wires[0].points[1]];
        assert!(!line.wires[0].closed);
        assert_eq!((a[1], a[2], b[1], b[2]), (0.0, 0.0, 0.0, 0.0));
        assert!(a[0] == -b[0] && b[0] >= 5.0);
        // The bead's wire: a closed circle of radius 1 in the xy plane.
        let bead = look(include_str!("../../../config/scenes/bead_on_wire.toml"));
        assert_eq!(bead.wires.len(), 1);
        assert!(bead.wires[0].closed);
        assert!(bead.wires[0]
            .points
            .iter()
            .all(|p| (Vec3::from(*p).norm() - 1.0).abs() < 1e-12 && p[2] == 0.0));
        // Plane colliders, one slab each.
        let bouncing = look(include_str!("../../../config/scenes/bouncing.toml"));
        assert_eq!(bouncing.colliders.len(), 2);
        assert!(bouncing.wires.is_empty() && bouncing.wire_planes.is_empty());
    }

    #[test]
    fn a_circle_wire_lies_on_its_circle() {
        let (c, n) = (Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 1.0));
        let wire = circle(&c, &n, 0.5);
        assert_eq!(wire.points.len(), CIRCLE_POINTS);
        for p in &wire.points {
            let d = Vec3::from(*p) - c;
            assert!((d.norm() - 0.5).abs() < 1e-12);
            assert!(d.dot(&n).abs() < 1e-12);
        }
    }
}
