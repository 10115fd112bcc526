//! The procedural object library of the synthetic benchmark (DESIGN §8).
//!
//! Every object is an exact parry3d [`SharedShape`]; non-convex objects (mug,
//! bowl, L-bracket) are `Compound`s of convex parts, so rapier can simulate
//! the very shape that labels and rendering ray-cast. Objects are generated
//! from `(library, split, index, seed)` alone, so `library(.., n, seed)` is a
//! prefix of `library(.., n + 1, seed)` and never depends on thread timing.
//!
//! Splits, as GraspNet's:
//! - *seen*: the training families at their training size/proportion ranges;
//! - *similar*: the same families with proportions outside those ranges
//!   (plates, sticks, discs, slender cones, elongated hulls, thin brackets);
//! - *novel*: families never used in training (capsule, superquadric, bowl).
//!
//! Two libraries ([`Library`]): *primitives*, the first one, nearly all
//! shapes whose visible side tells the hidden one; and *irregular*, where half
//! the training objects are clusters of random convex lumps and the novel
//! split holds dumbbells with unequal random ends, so that a single view
//! leaves the hidden side uncertain (what local occupancy is meant to infer).
//!
//! Sizes: every object has a cross-section a 0.1 m parallel-jaw opening can
//! close on (some extent below ~0.08 m). Axis-symmetric shapes (cylinder,
//! cone, capsule, mug, bowl) have their axis along object **y** (parry's
//! convention; mug and bowl open towards +y). The object frame's origin is the
//! centre of the shape's bounding box.

use std::f32::consts::PI;

use parry3d::math::{Pose, Rot3, Vector as PVec};
use parry3d::shape::{Shape, SharedShape};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::convert::{pose_from_parry, vector_from_parry};
use crate::geometry::voxel::{VoxelMap, voxel_key};
use crate::geometry::{Isometry3, Point3, Vector3};
use crate::synth::raycast::ExactShape;

/// Which benchmark split an object belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training families at training ranges.
    Seen,
    /// Training families, proportions outside the training ranges.
    Similar,
    /// Families never used in training.
    Novel,
}

impl Split {
    /// All splits.
    pub const ALL: [Split; 3] = [Split::Seen, Split::Similar, Split::Novel];

    /// Lower-case name ("seen", "similar", "novel").
    pub fn name(self) -> &'static str {
        match self {
            Split::Seen => "seen",
            Split::Similar => "similar",
            Split::Novel => "novel",
        }
    }

    /// The families this split draws from, cycled in this order.
    pub fn families(self) -> &'static [Family] {
        use Family::*;
        match self {
            Split::Seen | Split::Similar => {
                &[Box, Cylinder, Mug, Sphere, Cone, LBracket, ConvexHull]
            }
            Split::Novel => &[Capsule, Superquadric, Bowl],
        }
    }

    /// Offset added to the index to form globally unique object ids.
    pub fn id_offset(self) -> u32 {
        match self {
            Split::Seen => 0,
            Split::Similar => 1000,
            Split::Novel => 2000,
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "seen" => Ok(Split::Seen),
            "similar" => Ok(Split::Similar),
            "novel" => Ok(Split::Novel),
            other => Err(format!("unknown split {other:?} (seen, similar, novel)")),
        }
    }
}

/// Which object library a dataset draws from (stored in its manifest).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Library {
    /// The first library: boxes, cylinders, spheres, cones, hulls, mugs and
    /// brackets; novel capsules, superquadrics and bowls.
    #[default]
    Primitives,
    /// Half the seen and similar objects are clusters of random convex
    /// lumps; novel adds dumbbells with unequal random ends.
    Irregular,
}

impl Library {
    /// The families `split` draws from in this library, cycled in this order.
    pub fn families(self, split: Split) -> &'static [Family] {
        use Family::*;
        match (self, split) {
            (Library::Primitives, _) => split.families(),
            (Library::Irregular, Split::Seen | Split::Similar) => &[
                Cluster, Box, Cluster, Mug, Cluster, Cylinder, Cluster, LBracket, Cluster,
                ConvexHull,
            ],
            (Library::Irregular, Split::Novel) => &[Dumbbell, Bowl, Dumbbell, Superquadric],
        }
    }
}

/// A procedural object family. `dims` in [`ObjectSpec`] are per family (m):
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    /// `[size_x, size_y, size_z]`.
    Box,
    /// `[radius, height]`, axis y.
    Cylinder,
    /// `[radius]`.
    Sphere,
    /// `[base_radius, height]`, axis y, apex at +y.
    Cone,
    /// `[semi_x, semi_y, semi_z]`: hull of 24 random points on that ellipsoid.
    ConvexHull,
    /// `[radius, height, wall, handle_reach]`: open cup (16 wall slabs, base) with a C handle on +x.
    Mug,
    /// `[arm_x, arm_y, width_z, thickness]`: two plates meeting at a right angle.
    LBracket,
    /// `[radius, half_length]`, axis y.
    Capsule,
    /// `[a, b, c, e1, e2]`: hull of a sampled convex superquadric (0.5 ≤ e ≤ 1).
    Superquadric,
    /// `[rim_radius, height, wall]`: base disc and 16 outward-leaning wall slabs.
    Bowl,
    /// `[size_x, size_y, size_z]`: three random convex lumps (hulls of 14
    /// points on random ellipsoids) inside that box, around a central one.
    Cluster,
    /// `[radius_a, radius_b, bar_length, bar_radius]`: two random lumps of
    /// unequal size joined by a bar along x.
    Dumbbell,
}

impl Family {
    /// snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Family::Box => "box",
            Family::Cylinder => "cylinder",
            Family::Sphere => "sphere",
            Family::Cone => "cone",
            Family::ConvexHull => "convex_hull",
            Family::Mug => "mug",
            Family::LBracket => "l_bracket",
            Family::Capsule => "capsule",
            Family::Superquadric => "superquadric",
            Family::Bowl => "bowl",
            Family::Cluster => "cluster",
            Family::Dumbbell => "dumbbell",
        }
    }
}

/// Everything an object is built from; the same spec always builds the same
/// shape (it is also the object's part of the label cache key).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObjectSpec {
    /// Shape family.
    pub family: Family,
    /// Family-specific dimensions (m, exponents unitless), see [`Family`].
    pub dims: Vec<f32>,
    /// Seed for the random parts of the shape (convex hull points).
    pub seed: u64,
}

/// Why an object could not be built.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ObjectError {
    /// Wrong number of dimensions, or a non-positive / non-finite one.
    #[error("{family:?} needs {expected} positive finite dims, got {got:?}")]
    BadDims {
        /// The family.
        family: Family,
        /// How many it needs.
        expected: usize,
        /// What it got.
        got: Vec<f32>,
    },
    /// The convex hull of the generated points is degenerate.
    #[error("degenerate convex hull for {0:?}")]
    DegenerateHull(Family),
}

/// A ray hit on an object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    /// Distance along the (unit) ray direction.
    pub distance: f32,
    /// Hit point.
    pub point: Point3,
    /// Outward unit surface normal at the hit.
    pub normal: Vector3,
}

/// One library object.
#[derive(Clone)]
pub struct ObjectModel {
    /// Globally unique id (`split.id_offset() + index`).
    pub id: u32,
    /// Readable name, e.g. `seen-003-sphere`.
    pub name: String,
    /// Family.
    pub family: Family,
    /// Split.
    pub split: Split,
    /// The parameters it was built from.
    pub spec: ObjectSpec,
    /// The exact shape, in the object frame.
    pub shape: SharedShape,
    /// Half extents of the object-frame bounding box (centred at the origin).
    pub half_extents: Vector3,
    /// Closed-form ray casts and containment on the same parts.
    exact: ExactShape,
}

impl std::fmt::Debug for ObjectModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ObjectModel")
            .field("id", &self.id)
            .field("name", &self.name)
            .field("spec", &self.spec)
            .field("half_extents", &self.half_extents)
            .finish()
    }
}

/// The first `count` objects of `split` in `library` for `seed` (families
/// cycle in [`Library::families`] order; object `i` depends only on
/// `(library, split, i, seed)`).
pub fn library(library: Library, split: Split, count: usize, seed: u64) -> Vec<ObjectModel> {
    (0..count)
        .map(|i| library_object(library, split, i, seed))
        .collect()
}

/// Object `index` of `split` in `library` for `seed`.
pub fn library_object(library: Library, split: Split, index: usize, seed: u64) -> ObjectModel {
    let families = library.families(split);
    let family = families[index % families.len()];
    let variant = index / families.len();
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed ^ (split.id_offset() as u64 + index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    // A hull can in principle be degenerate; resample (deterministically) until it is not.
    loop {
        let spec = ObjectSpec {
            family,
            dims: sample_dims(family, split, variant, &mut rng),
            seed: rng.random(),
        };
        if let Ok(obj) = ObjectModel::build(split.id_offset() + index as u32, split, spec) {
            return obj;
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    rng.random_range(lo..hi)
}

/// Family dimensions. Seen = the training ranges; similar = the same
/// families with a proportion outside them (two alternatives per family,
/// alternating with `variant`); novel = its own families.
fn sample_dims(family: Family, split: Split, variant: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let similar = split == Split::Similar;
    let alt = variant % 2 == 1;
    let mut u = |lo: f32, hi: f32| uniform(rng, lo, hi);
    match family {
        Family::Box if !similar => vec![u(0.03, 0.07), u(0.03, 0.07), u(0.04, 0.11)],
        // Plates (one side 12–24 mm) or sticks (two sides 15–25 mm, long 12–16 cm).
        Family::Box if !alt => vec![u(0.06, 0.13), u(0.012, 0.024), u(0.05, 0.11)],
        Family::Box => vec![u(0.015, 0.025), u(0.12, 0.16), u(0.015, 0.025)],
        Family::Cylinder if !similar => vec![u(0.018, 0.035), u(0.05, 0.12)],
        // Squat discs or slender rods (h/r outside the training 1.4–6.7).
        Family::Cylinder if !alt => vec![u(0.037, 0.045), u(0.02, 0.045)],
        Family::Cylinder => vec![u(0.008, 0.014), u(0.11, 0.16)],
        Family::Sphere if !similar => vec![u(0.02, 0.035)],
        Family::Sphere if !alt => vec![u(0.012, 0.018)],
        Family::Sphere => vec![u(0.037, 0.042)],
        Family::Cone if !similar => vec![u(0.025, 0.04), u(0.05, 0.1)],
        Family::Cone if !alt => vec![u(0.018, 0.025), u(0.11, 0.15)],
        Family::Cone => vec![u(0.04, 0.045), u(0.025, 0.04)],
        Family::ConvexHull if !similar => vec![u(0.02, 0.035), u(0.02, 0.035), u(0.025, 0.05)],
        Family::ConvexHull if !alt => vec![u(0.06, 0.08), u(0.012, 0.02), u(0.015, 0.025)],
        Family::ConvexHull => vec![u(0.04, 0.055), u(0.04, 0.055), u(0.01, 0.015)],
        Family::Mug if !similar => vec![u(0.03, 0.04), u(0.07, 0.1), 0.005, u(0.02, 0.03)],
        Family::Mug if !alt => vec![u(0.022, 0.028), u(0.1, 0.13), 0.004, u(0.015, 0.02)],
        Family::Mug => vec![u(0.042, 0.046), u(0.04, 0.055), 0.006, u(0.025, 0.03)],
        Family::LBracket if !similar => {
            vec![u(0.06, 0.1), u(0.06, 0.1), u(0.03, 0.05), u(0.01, 0.02)]
        }
        Family::LBracket if !alt => {
            vec![u(0.06, 0.1), u(0.06, 0.1), u(0.03, 0.05), u(0.004, 0.008)]
        }
        Family::LBracket => vec![
            u(0.12, 0.15),
            u(0.03, 0.045),
            u(0.015, 0.025),
            u(0.01, 0.02),
        ],
        Family::Capsule => vec![u(0.015, 0.03), u(0.02, 0.05)],
        Family::Superquadric => vec![
            u(0.02, 0.04),
            u(0.02, 0.04),
            u(0.02, 0.045),
            u(0.5, 1.0),
            u(0.5, 1.0),
        ],
        Family::Bowl => vec![u(0.04, 0.06), u(0.03, 0.05), u(0.004, 0.007)],
        Family::Cluster if !similar => vec![u(0.05, 0.08), u(0.04, 0.07), u(0.04, 0.08)],
        // Elongated or flat clusters.
        Family::Cluster if !alt => vec![u(0.11, 0.14), u(0.035, 0.05), u(0.035, 0.05)],
        Family::Cluster => vec![u(0.07, 0.09), u(0.02, 0.03), u(0.07, 0.09)],
        Family::Dumbbell => vec![
            u(0.015, 0.025),
            u(0.025, 0.035),
            u(0.04, 0.07),
            u(0.006, 0.01),
        ],
    }
}

fn dims_needed(family: Family) -> usize {
    match family {
        Family::Sphere => 1,
        Family::Cylinder | Family::Cone | Family::Capsule => 2,
        Family::Box | Family::ConvexHull | Family::Bowl | Family::Cluster => 3,
        Family::Mug | Family::LBracket | Family::Dumbbell => 4,
        Family::Superquadric => 5,
    }
}

/// A pose made of a translation and a rotation about y.
fn pose_y(t: [f32; 3], angle_y: f32) -> Pose {
    Pose::from_parts(PVec::new(t[0], t[1], t[2]), Rot3::from_rotation_y(angle_y))
}

/// Ring of `n` wall slabs (radial thickness `wall`) standing on the circle of
/// outer radius `radius`, from height `y0` to `y1`, leaning outward so the
/// outer radius grows by `flare` from bottom to top.
fn wall_ring(
    n: usize,
    radius: f32,
    wall: f32,
    y0: f32,
    y1: f32,
    flare: f32,
) -> Vec<(Pose, SharedShape)> {
    let height = y1 - y0;
    let lean = (flare / height).atan();
    let length = (height * height + flare * flare).sqrt();
    let top_radius = radius + flare;
    let half_tangent = top_radius * (PI / n as f32).tan() + wall;
    let slab = SharedShape::cuboid(wall / 2.0, length / 2.0, half_tangent);
    (0..n)
        .map(|k| {
            let phi = 2.0 * PI * k as f32 / n as f32;
            let rc = radius - wall / 2.0 + flare / 2.0;
            // Lean about the slab's tangential (local z) axis, then turn to phi.
            let rot = Rot3::from_rotation_y(-phi) * Rot3::from_rotation_z(-lean);
            let t = PVec::new(rc * phi.cos(), (y0 + y1) / 2.0, rc * phi.sin());
            (Pose::from_parts(t, rot), slab.clone())
        })
        .collect()
}

/// `count` points on the ellipsoid of semi-axes `semi` (directions uniform
/// in the unit ball's shell, then scaled), centred at the origin.
fn ellipsoid_points(rng: &mut ChaCha8Rng, count: usize, semi: [f32; 3]) -> Vec<PVec> {
    (0..count)
        .map(|_| {
            let dir = loop {
                let v = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                let n = v.norm();
                if n > 0.1 && n <= 1.0 {
                    break v / n;
                }
            };
            PVec::new(dir.x * semi[0], dir.y * semi[1], dir.z * semi[2])
        })
        .collect()
}

/// A random convex lump: the hull of 14 points on an ellipsoid of semi-axes
/// `semi`, at `centre`.
fn lump(
    rng: &mut ChaCha8Rng,
    semi: [f32; 3],
    centre: PVec,
    family: Family,
) -> Result<(Pose, SharedShape), ObjectError> {
    let hull = checked_hull(&ellipsoid_points(rng, 14, semi), family)?;
    Ok((Pose::from_parts(centre, Rot3::IDENTITY), hull))
}

/// Parts of a composite family, before re-centring.
fn composite_parts(spec: &ObjectSpec) -> Result<Vec<(Pose, SharedShape)>, ObjectError> {
    let d = &spec.dims;
    Ok(match spec.family {
        Family::Mug => {
            let (r, h, wall, reach) = (d[0], d[1], d[2], d[3]);
            let mut parts = vec![(
                pose_y([0.0, wall / 2.0, 0.0], 0.0),
                SharedShape::cylinder(wall / 2.0, r),
            )];
            parts.extend(wall_ring(16, r, wall, wall, h, 0.0));
            // C handle on +x: two arms out of the wall and a vertical grip.
            let (bar, depth_z) = (0.007, 0.006);
            let (y_lo, y_hi) = (0.25 * h, 0.8 * h);
            let arm = SharedShape::cuboid(reach / 2.0 + wall / 2.0, bar / 2.0, depth_z);
            let x_arm = r - wall / 2.0 + reach / 2.0;
            parts.push((pose_y([x_arm, y_lo, 0.0], 0.0), arm.clone()));
            parts.push((pose_y([x_arm, y_hi, 0.0], 0.0), arm));
            let grip = SharedShape::cuboid(bar / 2.0, (y_hi - y_lo) / 2.0 + bar / 2.0, depth_z);
            parts.push((pose_y([r + reach, (y_lo + y_hi) / 2.0, 0.0], 0.0), grip));
            parts
        }
        Family::Bowl => {
            let (r, h, wall) = (d[0], d[1], d[2]);
            let base_r = 0.55 * r;
            let mut parts = vec![(
                pose_y([0.0, wall / 2.0, 0.0], 0.0),
                SharedShape::cylinder(wall / 2.0, base_r + wall),
            )];
            parts.extend(wall_ring(
                16,
                base_r + wall,
                wall,
                0.0,
                h,
                r - base_r - wall,
            ));
            parts
        }
        Family::LBracket => {
            let (ax, ay, wz, t) = (d[0], d[1], d[2], d[3]);
            vec![
                (
                    pose_y([ax / 2.0, t / 2.0, 0.0], 0.0),
                    SharedShape::cuboid(ax / 2.0, t / 2.0, wz / 2.0),
                ),
                (
                    pose_y([t / 2.0, ay / 2.0, 0.0], 0.0),
                    SharedShape::cuboid(t / 2.0, ay / 2.0, wz / 2.0),
                ),
            ]
        }
        Family::Cluster => {
            let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
            let size = [d[0], d[1], d[2]];
            // A central lump, then two more whose centres keep them inside the box.
            let central = size.map(|s| s * rng.random_range(0.3..0.4));
            let mut parts = vec![lump(&mut rng, central, PVec::ZERO, spec.family)?];
            for _ in 0..2 {
                let semi = size.map(|s| s * rng.random_range(0.25..0.4));
                let centre: [f32; 3] = std::array::from_fn(|k| {
                    rng.random_range(-1.0..1.0) * (size[k] / 2.0 - semi[k])
                });
                parts.push(lump(&mut rng, semi, PVec::from(centre), spec.family)?);
            }
            parts
        }
        Family::Dumbbell => {
            let (ra, rb, length, bar) = (d[0], d[1], d[2], d[3]);
            let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
            let mut end = |r: f32, x: f32| {
                let semi = [
                    r,
                    r * rng.random_range(0.7..1.0),
                    r * rng.random_range(0.7..1.0),
                ];
                lump(&mut rng, semi, PVec::new(x, 0.0, 0.0), spec.family)
            };
            let (a, b) = (end(ra, 0.0)?, end(rb, length)?);
            // The bar runs between the two centres; parry's cylinders stand on y.
            let rod = (
                Pose::from_parts(
                    PVec::new(length / 2.0, 0.0, 0.0),
                    Rot3::from_rotation_z(PI / 2.0),
                ),
                SharedShape::cylinder(length / 2.0, bar),
            );
            vec![a, b, rod]
        }
        _ => unreachable!("composite_parts is only called for composite families"),
    })
}

/// Points of a convex superquadric surface (exponents e1 along latitude, e2
/// longitude): 7 latitude rings of 16 plus the two poles.
fn superquadric_points(a: f32, b: f32, c: f32, e1: f32, e2: f32) -> Vec<PVec> {
    let f = |w: f32, e: f32| w.signum() * w.abs().powf(e);
    let mut pts = vec![PVec::new(0.0, 0.0, -c), PVec::new(0.0, 0.0, c)];
    for i in 1..8 {
        let eta = -PI / 2.0 + PI * i as f32 / 8.0;
        for j in 0..16 {
            // Stagger alternate rings so no four points are coplanar by symmetry.
            let omega = -PI + 2.0 * PI * (j as f32 + 0.5 * (i % 2) as f32) / 16.0;
            pts.push(PVec::new(
                a * f(eta.cos(), e1) * f(omega.cos(), e2),
                b * f(eta.cos(), e1) * f(omega.sin(), e2),
                c * f(eta.sin(), e1),
            ));
        }
    }
    pts
}

/// A convex hull whose faces are consistent: every input point on the inner
/// side of every face plane (parry merges near-coplanar facets, which can
/// leave faces whose plane cuts the hull; such hulls are rejected).
fn checked_hull(points: &[PVec], family: Family) -> Result<SharedShape, ObjectError> {
    let shape = SharedShape::convex_hull(points).ok_or(ObjectError::DegenerateHull(family))?;
    let poly = shape
        .as_convex_polyhedron()
        .ok_or(ObjectError::DegenerateHull(family))?;
    let (pts, adj) = (poly.points(), poly.vertices_adj_to_face());
    let consistent = poly.faces().iter().all(|f| {
        let n = f.normal;
        let d = n.dot(pts[adj[f.first_vertex_or_edge as usize] as usize]);
        d > 0.0 && n.is_finite() && points.iter().all(|p| n.dot(*p) <= d + 1e-6)
    });
    if consistent {
        Ok(shape)
    } else {
        Err(ObjectError::DegenerateHull(family))
    }
}

impl ObjectModel {
    /// Builds the object of `spec`, re-centred on its bounding box.
    pub fn build(id: u32, split: Split, spec: ObjectSpec) -> Result<Self, ObjectError> {
        let family = spec.family;
        let d = &spec.dims;
        if d.len() != dims_needed(family) || d.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            return Err(ObjectError::BadDims {
                family,
                expected: dims_needed(family),
                got: d.clone(),
            });
        }
        let shape = match family {
            Family::Box => SharedShape::cuboid(d[0] / 2.0, d[1] / 2.0, d[2] / 2.0),
            Family::Cylinder => SharedShape::cylinder(d[1] / 2.0, d[0]),
            Family::Sphere => SharedShape::ball(d[0]),
            Family::Cone => SharedShape::cone(d[1] / 2.0, d[0]),
            Family::Capsule => SharedShape::capsule_y(d[1], d[0]),
            Family::ConvexHull => {
                let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
                let pts = ellipsoid_points(&mut rng, 24, [d[0], d[1], d[2]]);
                let lo = pts.iter().fold(PVec::splat(f32::MAX), |a, p| a.min(*p));
                let hi = pts.iter().fold(PVec::splat(f32::MIN), |a, p| a.max(*p));
                let centred: Vec<PVec> = pts.iter().map(|p| *p - (lo + hi) / 2.0).collect();
                checked_hull(&centred, family)?
            }
            Family::Superquadric => {
                checked_hull(&superquadric_points(d[0], d[1], d[2], d[3], d[4]), family)?
            }
            Family::Mug | Family::Bowl | Family::LBracket | Family::Cluster | Family::Dumbbell => {
                let parts = composite_parts(&spec)?;
                let aabb = SharedShape::compound(parts.clone()).compute_local_aabb();
                let centre = (aabb.mins + aabb.maxs) / 2.0;
                let shifted = parts
                    .into_iter()
                    .map(|(p, s)| (Pose::from_parts(p.translation - centre, p.rotation), s))
                    .collect();
                SharedShape::compound(shifted)
            }
        };
        let aabb = shape.compute_local_aabb();
        let half_extents = vector_from_parry((aabb.maxs - aabb.mins) / 2.0);
        Ok(Self {
            exact: ExactShape::new(&shape),
            id,
            name: format!(
                "{}-{:03}-{}",
                split.name(),
                id - split.id_offset().min(id),
                family.name()
            ),
            family,
            split,
            spec,
            shape,
            half_extents,
        })
    }

    /// Casts a ray in the object frame (`dir` need not be unit; the returned
    /// distance is in metres), exactly (see [`crate::synth::raycast`]).
    /// `solid`: a ray starting inside hits at distance 0.
    pub fn cast_local_ray(
        &self,
        origin: &Point3,
        dir: &Vector3,
        max_distance: f32,
        solid: bool,
    ) -> Option<RayHit> {
        let n = dir.norm();
        if n == 0.0 || !n.is_finite() {
            return None;
        }
        let unit = dir / n;
        let (distance, normal) = self.exact.cast_ray(origin, &unit, max_distance, solid)?;
        Some(RayHit {
            distance,
            point: origin + unit * distance,
            normal,
        })
    }

    /// The closed-form query form of the shape (ray casts, containment).
    pub fn exact(&self) -> &ExactShape {
        &self.exact
    }

    /// Casts a ray given in frame F against the object placed at `pose`
    /// (object frame -> F); the hit is reported in F.
    pub fn cast_ray(
        &self,
        pose: &Isometry3,
        origin: &Point3,
        dir: &Vector3,
        max_distance: f32,
        solid: bool,
    ) -> Option<RayHit> {
        let inv = pose.inverse();
        let hit = self.cast_local_ray(&(inv * origin), &(inv * dir), max_distance, solid)?;
        Some(RayHit {
            distance: hit.distance,
            point: pose * hit.point,
            normal: pose * hit.normal,
        })
    }

    /// Whether an object-frame point is inside (or on) the object.
    pub fn contains_local(&self, p: &Point3) -> bool {
        self.exact.contains(p)
    }

    /// Whether a point of frame F is inside the object placed at `pose`.
    pub fn contains(&self, pose: &Isometry3, p: &Point3) -> bool {
        self.contains_local(&(pose.inverse() * p))
    }

    /// Outward unit normal of the surface at an object-frame point on (or
    /// within ~2 mm of) the surface: short exact ray casts towards `p` from
    /// 14 directions, keeping the hit nearest to `p`. `None` if none lands
    /// within 2 mm (the point is not near the surface, or deep in a crevice).
    pub fn surface_normal_local(&self, p: &Point3) -> Option<Vector3> {
        const PROBE: f32 = 0.002;
        let mut best: Option<(f32, Vector3)> = None;
        for i in 0..14 {
            let dir = if i < 6 {
                Vector3::ith(i / 2, if i % 2 == 0 { 1.0 } else { -1.0 })
            } else {
                let k = i - 6;
                Vector3::new(
                    if k & 1 == 0 { 1.0 } else { -1.0 },
                    if k & 2 == 0 { 1.0 } else { -1.0 },
                    if k & 4 == 0 { 1.0 } else { -1.0 },
                )
                .normalize()
            };
            let start = p + dir * PROBE;
            let Some(hit) = self.cast_local_ray(&start, &-dir, 2.0 * PROBE, true) else {
                continue;
            };
            if hit.distance <= 0.0 {
                continue;
            }
            let miss = (hit.point - p).norm();
            if miss <= PROBE && best.is_none_or(|(m, _)| miss < m) {
                best = Some((miss, hit.normal));
            }
        }
        best.map(|(_, n)| n)
    }

    /// Convex parts with their poses in the object frame (one part, at the
    /// identity, for a convex object).
    pub fn parts(&self) -> Vec<(Isometry3, SharedShape)> {
        match self.shape.as_compound() {
            Some(c) => c
                .shapes()
                .iter()
                .map(|(p, s)| (pose_from_parry(p), s.clone()))
                .collect(),
            None => vec![(Isometry3::identity(), self.shape.clone())],
        }
    }

    /// Outer-surface samples (point, outward normal) at roughly `spacing`
    /// (one per `spacing` voxel), deterministic for `seed`. Samples come from
    /// tessellated parts, are snapped onto the exact surface by a short ray
    /// cast along the normal (which also gives the exact normal), and are
    /// dropped where they lie inside another part (internal faces).
    pub fn surface_samples(&self, spacing: f32, seed: u64) -> Vec<(Point3, Vector3)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // ~6 candidates per output cell so that nearly every surface voxel gets one.
        let density = 6.0 / (spacing * spacing);
        let mut picked: VoxelMap<()> = VoxelMap::default();
        let mut out = Vec::new();
        for (pose, part) in self.parts() {
            let (verts, tris) = part_trimesh(part.as_ref());
            let centre = verts
                .iter()
                .fold(Vector3::zeros(), |acc, v| acc + vector_from_parry(*v))
                / verts.len().max(1) as f32;
            for tri in tris {
                let [a, b, c] = tri.map(|i| vector_from_parry(verts[i as usize]));
                let cross = (b - a).cross(&(c - a));
                let area = cross.norm() / 2.0;
                if area <= 0.0 {
                    continue;
                }
                let mut n = cross.normalize();
                if n.dot(&((a + b + c) / 3.0 - centre)) < 0.0 {
                    n = -n;
                }
                let expected = area * density;
                let count =
                    expected.floor() as usize + usize::from(rng.random::<f32>() < expected.fract());
                for _ in 0..count {
                    let (mut s, mut t) = (rng.random::<f32>(), rng.random::<f32>());
                    if s + t > 1.0 {
                        (s, t) = (1.0 - s, 1.0 - t);
                    }
                    let p_part = a + (b - a) * s + (c - a) * t;
                    let p = pose * Point3::from(p_part);
                    let n_obj = pose * n;
                    let start = p + n_obj * 0.002;
                    let Some(hit) = self.cast_local_ray(&start, &-n_obj, 0.004, true) else {
                        continue;
                    };
                    if hit.distance <= 0.0 || hit.normal.dot(&n_obj) < 0.5 {
                        continue;
                    }
                    if picked.insert(voxel_key(&hit.point, spacing), ()).is_none() {
                        out.push((hit.point, hit.normal));
                    }
                }
            }
        }
        out
    }

    /// Object-frame surface points at roughly `spacing` (e.g. the eval's 8 mm
    /// model cloud), deterministic.
    pub fn surface_points(&self, spacing: f32) -> Vec<Point3> {
        self.surface_samples(spacing, 0x5EED)
            .into_iter()
            .map(|(p, _)| p)
            .collect()
    }
}

/// A triangle mesh of a convex part (fine enough for sampling: the samples
/// are snapped onto the exact surface afterwards).
fn part_trimesh(shape: &dyn Shape) -> (Vec<PVec>, Vec<[u32; 3]>) {
    if let Some(s) = shape.as_cuboid() {
        s.to_trimesh()
    } else if let Some(s) = shape.as_ball() {
        s.to_trimesh(48, 24)
    } else if let Some(s) = shape.as_cylinder() {
        s.to_trimesh(48)
    } else if let Some(s) = shape.as_cone() {
        s.to_trimesh(48)
    } else if let Some(s) = shape.as_capsule() {
        s.to_trimesh(48, 24)
    } else if let Some(s) = shape.as_convex_polyhedron() {
        s.to_trimesh()
    } else {
        (Vec::new(), Vec::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn library_is_deterministic_prefix_stable_and_split_disjoint() {
        let a = library(Library::Primitives, Split::Seen, 9, 7);
        let b = library(Library::Primitives, Split::Seen, 12, 7);
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.spec, y.spec);
            assert_eq!(x.id, y.id);
        }
        assert_ne!(
            library(Library::Primitives, Split::Seen, 3, 8)[0].spec,
            a[0].spec
        );
        let novel = library(Library::Primitives, Split::Novel, 6, 7);
        for o in &novel {
            assert!(!Split::Seen.families().contains(&o.family), "{}", o.name);
            assert!(o.id >= 2000);
        }
        let seen_families: Vec<Family> = a.iter().map(|o| o.family).collect();
        assert_eq!(seen_families[..7], *Split::Seen.families());
    }

    #[test]
    fn every_object_is_graspable_and_answers_queries() {
        let kinds = [Library::Primitives, Library::Irregular];
        for (kind, split) in kinds.into_iter().flat_map(|k| Split::ALL.map(|s| (k, s))) {
            for obj in library(kind, split, 14, 3) {
                let he = obj.half_extents;
                let min_extent = 2.0 * he.x.min(he.y).min(he.z);
                assert!(min_extent < 0.09, "{} too big to grasp: {he}", obj.name);
                assert!(he.max() < 0.12, "{}: {he}", obj.name);
                // A ray from outside towards the centre hits with an outward normal.
                let origin = Point3::new(0.3, 0.01, 0.02);
                let hit = obj
                    .cast_local_ray(&origin, &(Point3::origin() - origin), 1.0, true)
                    .unwrap_or_else(|| panic!("{} missed", obj.name));
                assert!(hit.normal.dot(&(origin - hit.point)) > 0.0, "{}", obj.name);
                assert!(!obj.contains_local(&origin));
                let n = obj
                    .surface_normal_local(&(hit.point + hit.normal * 0.001))
                    .unwrap();
                // Near the crease between two lumps the nearest surface 1 mm
                // out can be the other lump's: the probe's normal is checked
                // on the other families only.
                if obj.family == Family::Cluster || obj.family == Family::Dumbbell {
                    continue;
                }
                assert!(
                    n.dot(&hit.normal) > 0.7,
                    "{}: {n} vs {}",
                    obj.name,
                    hit.normal
                );
            }
        }
    }

    #[test]
    fn surface_samples_lie_on_the_outer_surface() {
        for obj in library(Library::Primitives, Split::Seen, 7, 1)
            .into_iter()
            .chain(library(Library::Primitives, Split::Novel, 3, 1))
            .chain(library(Library::Irregular, Split::Similar, 3, 1))
            .chain(library(Library::Irregular, Split::Novel, 1, 1))
        {
            let samples = obj.surface_samples(0.005, 1);
            assert!(samples.len() > 50, "{}: {}", obj.name, samples.len());
            // Just outside along the normal is free, just inside is solid
            // (a sample within 0.2 mm of an edge may see the other face).
            let bad = samples
                .iter()
                .filter(|(p, n)| {
                    obj.contains_local(&(p + n * 2e-4)) || !obj.contains_local(&(p - n * 2e-4))
                })
                .count();
            assert!(
                bad * 100 <= samples.len(),
                "{}: {bad} of {} samples off",
                obj.name,
                samples.len()
            );
        }
        // Mugs are hollow: the centre of the cup is empty space.
        let mug = library(Library::Primitives, Split::Seen, 3, 1).remove(2);
        assert_eq!(mug.family, Family::Mug);
        assert!(!mug.contains_local(&Point3::new(-0.01, 0.01, 0.0)));
    }

    /// The share of `obj`'s surface samples whose point just inside, mirrored
    /// through the bounding-box centre, is outside the object.
    fn mirrored_outside_share(obj: &ObjectModel) -> f32 {
        let samples = obj.surface_samples(0.005, 2);
        let outside = samples
            .iter()
            .filter(|(p, n)| !obj.contains_local(&Point3::from(-(p - n * 1e-3).coords)))
            .count();
        outside as f32 / samples.len() as f32
    }

    #[test]
    fn irregular_library_is_half_lumpy_and_not_point_symmetric() {
        let seen = library(Library::Irregular, Split::Seen, 10, 5);
        let clusters: Vec<_> = seen
            .iter()
            .filter(|o| o.family == Family::Cluster)
            .collect();
        assert_eq!(clusters.len(), 5);
        for o in library(Library::Irregular, Split::Novel, 4, 5) {
            let trained = Library::Irregular.families(Split::Seen);
            assert!(!trained.contains(&o.family), "{}", o.name);
        }
        // A box is its own mirror image; clusters and dumbbells are not.
        let cuboid = seen.iter().find(|o| o.family == Family::Box).unwrap();
        assert_eq!(mirrored_outside_share(cuboid), 0.0);
        let dumbbell = library(Library::Irregular, Split::Novel, 1, 5).remove(0);
        for o in clusters.into_iter().chain([&dumbbell]) {
            let share = mirrored_outside_share(o);
            assert!(share > 0.1, "{}: {share}", o.name);
        }
    }

    #[test]
    fn hulls_are_consistent() {
        for obj in library(Library::Primitives, Split::Novel, 30, 11)
            .into_iter()
            .chain(library(Library::Primitives, Split::Seen, 28, 11))
        {
            if let Some(poly) = obj.shape.as_convex_polyhedron() {
                assert!(obj.contains_local(&Point3::origin()), "{}", obj.name);
                for v in poly.points() {
                    let p = Point3::new(v.x, v.y, v.z) * 0.999;
                    assert!(obj.contains_local(&p), "{}", obj.name);
                }
            }
        }
    }

    #[test]
    fn box_dims_and_bad_specs() {
        let spec = ObjectSpec {
            family: Family::Box,
            dims: vec![0.04, 0.06, 0.1],
            seed: 0,
        };
        let obj = ObjectModel::build(5, Split::Seen, spec).unwrap();
        assert!((obj.half_extents - Vector3::new(0.02, 0.03, 0.05)).norm() < 1e-6);
        assert!(obj.contains_local(&Point3::new(0.019, 0.0, 0.0)));
        assert!(!obj.contains_local(&Point3::new(0.021, 0.0, 0.0)));
        let bad = ObjectSpec {
            family: Family::Mug,
            dims: vec![0.03, -1.0, 0.005, 0.02],
            seed: 0,
        };
        assert!(matches!(
            ObjectModel::build(0, Split::Seen, bad),
            Err(ObjectError::BadDims { .. })
        ));
    }
}
