//! Exact ray casts and containment for the library's convex parts.
//!
//! Why not parry's own: parry 0.31 casts rays on cylinders, cones and convex
//! polyhedra with GJK, whose relative tolerance (√(10·ε) ≈ 1e-3 of the
//! support scale) leaves hits ~0.2 mm off the surface and normals ~2° off
//! on 5 cm objects. Labels and the evaluator close jaws and test friction
//! cones on these hits, so every part here is intersected in closed form:
//! slabs (cuboid), quadratics (ball, cylinder, cone) and plane sets (hulls).
//! Capsules use parry's cast, which is already analytic.

use parry3d::shape::{Shape, SharedShape};

use crate::geometry::convert::{
    point_to_parry, pose_from_parry, vector_from_parry, vector_to_parry,
};
use crate::geometry::{Isometry3, Point3, Vector3};

/// One convex part in its own frame.
#[derive(Clone, Debug)]
enum Convex {
    Cuboid {
        half: Vector3,
    },
    Ball {
        radius: f32,
    },
    /// Axis y, `|y| <= half_height`.
    Cylinder {
        half_height: f32,
        radius: f32,
    },
    /// Axis y, base at `y = -half_height`, apex at `+half_height`.
    Cone {
        half_height: f32,
        radius: f32,
    },
    /// `n·p <= d` for every (outward unit n, d).
    Planes(Vec<(Vector3, f32)>),
    /// Anything else: parry's cast (analytic for capsules).
    Parry(SharedShape),
}

/// Where a ray enters and leaves a convex part: `(t_in, n_in, t_out, n_out)`.
type Span = (f32, Vector3, f32, Vector3);

/// The exact-query form of a shape: its convex parts with their poses.
#[derive(Clone, Debug)]
pub struct ExactShape {
    parts: Vec<(Isometry3, Convex)>,
    /// Bounding sphere (object-frame centre, radius) of each part, to skip
    /// parts a ray cannot reach (compounds have up to ~20 parts).
    spheres: Vec<(Point3, f32)>,
}

/// A hit: distance along the unit ray and the outward unit normal (the
/// normal is unspecified when the distance is 0, i.e. a solid cast from inside).
pub type Hit = (f32, Vector3);

impl ExactShape {
    /// Splits `shape` into convex parts (a compound's parts, or the shape itself).
    pub fn new(shape: &SharedShape) -> Self {
        let shapes: Vec<(Isometry3, SharedShape)> = match shape.as_compound() {
            Some(c) => c
                .shapes()
                .iter()
                .map(|(pose, s)| (pose_from_parry(pose), s.clone()))
                .collect(),
            None => vec![(Isometry3::identity(), shape.clone())],
        };
        let spheres = shapes
            .iter()
            .map(|(pose, s)| {
                let aabb = s.compute_local_aabb();
                let centre = Point3::from(vector_from_parry((aabb.mins + aabb.maxs) / 2.0));
                let radius =
                    vector_from_parry((aabb.maxs - aabb.mins) / 2.0).norm() * 1.0001 + 1e-6;
                (pose * centre, radius)
            })
            .collect();
        let parts = shapes
            .iter()
            .map(|(pose, s)| (*pose, convex_of(s)))
            .collect();
        Self { parts, spheres }
    }

    /// First hit of the ray `origin + t·dir` (`dir` unit) with `t <= max_t`.
    /// `solid`: a ray starting inside hits at 0; otherwise it reports where
    /// it leaves the part it starts in (or enters another, if sooner).
    pub fn cast_ray(&self, origin: &Point3, dir: &Vector3, max_t: f32, solid: bool) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for ((pose, part), (centre, radius)) in self.parts.iter().zip(&self.spheres) {
            // Skip parts whose bounding sphere the segment [0, reach] misses.
            let reach = best.map_or(max_t, |(t, _)| t.min(max_t));
            let oc = centre - origin;
            let along = oc.dot(dir).clamp(0.0, reach);
            if (oc - dir * along).norm_squared() > radius * radius {
                continue;
            }
            let o = pose.inverse_transform_point(origin);
            let d = pose.inverse_transform_vector(dir);
            let hit = match part {
                Convex::Parry(s) => {
                    let ray = parry3d::query::Ray::new(point_to_parry(&o), vector_to_parry(&d));
                    s.cast_local_ray_and_get_normal(&ray, max_t, solid)
                        .map(|h| (h.time_of_impact, vector_from_parry(h.normal)))
                }
                _ => span(part, &o, &d).and_then(|(t_in, n_in, t_out, n_out)| {
                    if t_in >= 0.0 {
                        Some((t_in, n_in))
                    } else if t_out >= 0.0 {
                        Some(if solid { (0.0, n_in) } else { (t_out, n_out) })
                    } else {
                        None
                    }
                }),
            };
            if let Some((t, n)) = hit
                && t <= max_t
                && best.is_none_or(|(bt, _)| t < bt)
            {
                best = Some((t, pose * n));
            }
        }
        best
    }

    /// Whether `p` is inside (or on) any part.
    pub fn contains(&self, p: &Point3) -> bool {
        self.parts.iter().any(|(pose, part)| {
            let q = pose.inverse_transform_point(p);
            match part {
                Convex::Cuboid { half } => (0..3).all(|a| q[a].abs() <= half[a]),
                Convex::Ball { radius } => q.coords.norm_squared() <= radius * radius,
                Convex::Cylinder {
                    half_height,
                    radius,
                } => q.y.abs() <= *half_height && q.x * q.x + q.z * q.z <= radius * radius,
                Convex::Cone {
                    half_height,
                    radius,
                } => {
                    let k = radius / (2.0 * half_height);
                    let r = k * (half_height - q.y);
                    q.y.abs() <= *half_height && q.x * q.x + q.z * q.z <= r * r
                }
                Convex::Planes(planes) => planes.iter().all(|(n, d)| n.dot(&q.coords) <= *d),
                Convex::Parry(s) => s.contains_local_point(point_to_parry(&q)),
            }
        })
    }
}

fn convex_of(shape: &SharedShape) -> Convex {
    let s: &dyn Shape = shape.as_ref();
    if let Some(c) = s.as_cuboid() {
        Convex::Cuboid {
            half: vector_from_parry(c.half_extents),
        }
    } else if let Some(b) = s.as_ball() {
        Convex::Ball { radius: b.radius }
    } else if let Some(c) = s.as_cylinder() {
        Convex::Cylinder {
            half_height: c.half_height,
            radius: c.radius,
        }
    } else if let Some(c) = s.as_cone() {
        Convex::Cone {
            half_height: c.half_height,
            radius: c.radius,
        }
    } else if let Some(p) = s.as_convex_polyhedron() {
        let pts = p.points();
        let adj = p.vertices_adj_to_face();
        Convex::Planes(
            p.faces()
                .iter()
                .map(|f| {
                    let n = vector_from_parry(f.normal).normalize();
                    let v = vector_from_parry(pts[adj[f.first_vertex_or_edge as usize] as usize]);
                    (n, n.dot(&v))
                })
                .collect(),
        )
    } else {
        Convex::Parry(shape.clone())
    }
}

/// Intersects the running span with the slab `lo <= o_a + t d_a <= hi`
/// along axis `axis` of the part (normals ±axis).
fn clip_slab(span: &mut Span, o: f32, d: f32, lo: f32, hi: f32, axis: Vector3) -> bool {
    if d == 0.0 {
        return lo <= o && o <= hi;
    }
    let (mut t0, mut t1) = ((lo - o) / d, (hi - o) / d);
    let (mut n0, mut n1) = (-axis, axis);
    if t0 > t1 {
        std::mem::swap(&mut t0, &mut t1);
        std::mem::swap(&mut n0, &mut n1);
    }
    if t0 > span.0 {
        span.0 = t0;
        span.1 = n0;
    }
    if t1 < span.2 {
        span.2 = t1;
        span.3 = n1;
    }
    span.0 <= span.2
}

/// The sub-intervals of the line where `a t² + b t + c <= 0` (f64).
fn quadratic_le0(a: f64, b: f64, c: f64) -> [Option<(f64, f64)>; 2] {
    const INF: f64 = f64::INFINITY;
    if a.abs() < 1e-18 {
        if b.abs() < 1e-18 {
            return [(c <= 0.0).then_some((-INF, INF)), None];
        }
        let r = -c / b;
        return [Some(if b > 0.0 { (-INF, r) } else { (r, INF) }), None];
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return [(a < 0.0).then_some((-INF, INF)), None];
    }
    // Numerically stable roots.
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    let (r0, r1) = if q == 0.0 { (0.0, 0.0) } else { (q / a, c / q) };
    let (lo, hi) = (r0.min(r1), r0.max(r1));
    if a > 0.0 {
        [Some((lo, hi)), None]
    } else {
        [Some((-INF, lo)), Some((hi, INF))]
    }
}

/// Intersects `span` with a quadric interval set; the part is convex, so at
/// most one piece survives. `normal(t)` gives the outward normal on the quadric.
fn clip_quadric(
    span: &mut Span,
    pieces: [Option<(f64, f64)>; 2],
    normal: impl Fn(f32) -> Vector3,
) -> bool {
    for (lo, hi) in pieces.into_iter().flatten() {
        let (lo, hi) = (lo as f32, hi as f32);
        if lo.max(span.0) <= hi.min(span.2) {
            if lo > span.0 {
                *span = (lo, normal(lo), span.2, span.3);
            }
            if hi < span.2 {
                span.2 = hi;
                span.3 = normal(hi);
            }
            return true;
        }
    }
    false
}

/// Entry/exit of the line `o + t d` (part frame) through a convex part.
fn span(part: &Convex, o: &Point3, d: &Vector3) -> Option<Span> {
    let mut s: Span = (
        f32::NEG_INFINITY,
        Vector3::zeros(),
        f32::INFINITY,
        Vector3::zeros(),
    );
    let (ox, oy, oz) = (f64::from(o.x), f64::from(o.y), f64::from(o.z));
    let (dx, dy, dz) = (f64::from(d.x), f64::from(d.y), f64::from(d.z));
    let ok = match part {
        Convex::Cuboid { half } => (0..3).all(|a| {
            let axis = Vector3::ith(a, 1.0);
            clip_slab(&mut s, o[a], d[a], -half[a], half[a], axis)
        }),
        Convex::Ball { radius } => {
            let r = f64::from(*radius);
            let pieces = quadratic_le0(
                dx * dx + dy * dy + dz * dz,
                2.0 * (ox * dx + oy * dy + oz * dz),
                ox * ox + oy * oy + oz * oz - r * r,
            );
            clip_quadric(&mut s, pieces, |t| (o + d * t).coords.normalize())
        }
        Convex::Cylinder {
            half_height,
            radius,
        } => {
            let r = f64::from(*radius);
            clip_slab(&mut s, o.y, d.y, -half_height, *half_height, Vector3::y())
                && clip_quadric(
                    &mut s,
                    quadratic_le0(
                        dx * dx + dz * dz,
                        2.0 * (ox * dx + oz * dz),
                        ox * ox + oz * oz - r * r,
                    ),
                    |t| {
                        let p = o + d * t;
                        Vector3::new(p.x, 0.0, p.z).normalize()
                    },
                )
        }
        Convex::Cone {
            half_height,
            radius,
        } => {
            let (h, k) = (
                f64::from(*half_height),
                f64::from(radius / (2.0 * half_height)),
            );
            let k2 = k * k;
            let e = h - oy;
            clip_slab(&mut s, o.y, d.y, -half_height, *half_height, Vector3::y())
                && clip_quadric(
                    &mut s,
                    quadratic_le0(
                        dx * dx + dz * dz - k2 * dy * dy,
                        2.0 * (ox * dx + oz * dz + k2 * e * dy),
                        ox * ox + oz * oz - k2 * e * e,
                    ),
                    |t| {
                        let p = o + d * t;
                        Vector3::new(p.x, (k2 * (h - f64::from(p.y))) as f32, p.z).normalize()
                    },
                )
        }
        Convex::Planes(planes) => planes.iter().all(|(n, dist)| {
            let (no, nd) = (n.dot(&o.coords), n.dot(d));
            if nd == 0.0 {
                return no <= *dist;
            }
            let t = (dist - no) / nd;
            if nd < 0.0 {
                if t > s.0 {
                    s.0 = t;
                    s.1 = *n;
                }
            } else if t < s.2 {
                s.2 = t;
                s.3 = *n;
            }
            s.0 <= s.2
        }),
        Convex::Parry(_) => false,
    };
    (ok && s.0 <= s.2 && s.0.is_finite() && s.2.is_finite()).then_some(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_hit(
        shape: &SharedShape,
        origin: Point3,
        target: Point3,
        expect_t: f32,
        expect_n: Vector3,
    ) {
        let exact = ExactShape::new(shape);
        let dir = (target - origin).normalize();
        let (t, n) = exact.cast_ray(&origin, &dir, 1.0, true).expect("hit");
        assert!((t - expect_t).abs() < 1e-6, "t {t} vs {expect_t}");
        assert!((n - expect_n).norm() < 1e-5, "n {n} vs {expect_n}");
    }

    #[test]
    fn analytic_hits_on_every_part_kind() {
        let o = Point3::new(0.3, 0.01, 0.0);
        check_hit(
            &SharedShape::cuboid(0.02, 0.03, 0.04),
            o,
            Point3::new(0.0, 0.01, 0.0),
            0.28,
            Vector3::x(),
        );
        check_hit(
            &SharedShape::ball(0.05),
            Point3::new(0.3, 0.0, 0.0),
            Point3::origin(),
            0.25,
            Vector3::x(),
        );
        check_hit(
            &SharedShape::cylinder(0.04, 0.025),
            o,
            Point3::new(0.0, 0.01, 0.0),
            0.275,
            Vector3::x(),
        );
        // Cone r 0.03, half height 0.05: at y = 0 the radius is 0.015; the
        // side normal leans up by atan(r / 2h).
        let k = 0.03f32 / 0.1;
        let n = Vector3::new(1.0, k, 0.0).normalize();
        check_hit(
            &SharedShape::cone(0.05, 0.03),
            Point3::new(0.3, 0.0, 0.0),
            Point3::origin(),
            0.285,
            n,
        );
        // From below: the base disc.
        check_hit(
            &SharedShape::cone(0.05, 0.03),
            Point3::new(0.0, -0.3, 0.0),
            Point3::origin(),
            0.25,
            -Vector3::y(),
        );
        let hull = SharedShape::convex_hull(&[
            parry3d::math::Vector::new(-0.02, -0.02, -0.02),
            parry3d::math::Vector::new(0.02, -0.02, -0.02),
            parry3d::math::Vector::new(-0.02, 0.02, -0.02),
            parry3d::math::Vector::new(-0.02, -0.02, 0.02),
            parry3d::math::Vector::new(0.02, 0.02, 0.02),
        ])
        .unwrap();
        check_hit(
            &hull,
            Point3::new(-0.005, -0.005, -0.3),
            Point3::new(-0.005, -0.005, 0.0),
            0.28,
            -Vector3::z(),
        );
    }

    #[test]
    fn solid_and_hollow_casts_from_inside_and_containment() {
        let cyl = ExactShape::new(&SharedShape::cylinder(0.04, 0.025));
        let inside = Point3::new(0.01, 0.0, 0.0);
        assert_eq!(
            cyl.cast_ray(&inside, &Vector3::x(), 1.0, true).unwrap().0,
            0.0
        );
        let (t, n) = cyl.cast_ray(&inside, &Vector3::x(), 1.0, false).unwrap();
        assert!((t - 0.015).abs() < 1e-6 && (n - Vector3::x()).norm() < 1e-6);
        assert!(cyl.contains(&inside) && !cyl.contains(&Point3::new(0.0, 0.041, 0.0)));
        assert!(
            cyl.cast_ray(&Point3::new(0.3, 0.05, 0.0), &-Vector3::x(), 1.0, true)
                .is_none()
        );
        assert!(
            cyl.cast_ray(&Point3::new(0.3, 0.0, 0.0), &-Vector3::x(), 0.2, true)
                .is_none()
        );
        let cone = ExactShape::new(&SharedShape::cone(0.05, 0.03));
        assert!(
            cone.contains(&Point3::new(0.0, 0.049, 0.0))
                && !cone.contains(&Point3::new(0.01, 0.04, 0.0))
        );
    }
}
