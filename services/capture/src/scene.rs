//! The static world: point scatterers with a radar cross-section, and reflecting planes
//! (vertical wall segments and an optional floor) that make multipath ghosts by the image
//! method and, when opaque, hide what is behind them.
//!
//! All coordinates are world (`odom`) metres, z up from the floor.

use rayon::prelude::*;

use crate::SimError;

/// A point scatterer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scatterer {
    /// World position (x, y, z), m.
    pub position: [f64; 3],
    /// Radar cross-section, m² (isotropic: the same for every aspect and bistatic angle).
    pub rcs_m2: f64,
}

impl Scatterer {
    pub fn new(position: [f64; 3], rcs_m2: f64) -> Self {
        Self { position, rcs_m2 }
    }
}

/// A vertical planar face between the floor-plan points `a` and `b`, from `z_min` to `z_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub z_min: f64,
    pub z_max: f64,
    /// Amplitude reflection coefficient in [-1, 1] (negative: a phase flip, as for a
    /// conductor or a dielectric at horizontal polarisation). Zero: no ghosts.
    pub reflection: f64,
    /// Whether the face blocks the paths that cross it.
    pub opaque: bool,
}

/// The floor: a horizontal reflecting plane at height `z` (never blocks: all paths run above it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    pub z: f64,
    pub reflection: f64,
}

/// What a propagation path does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathKind {
    /// radar → scatterer → radar.
    Direct,
    /// radar → scatterer → reflector → radar, or the reciprocal.
    Mixed,
    /// radar → reflector → scatterer → reflector → radar.
    Double,
}

/// One propagation path, by the image method: the first leg leaves the radar towards
/// `departure` and the last leg arrives from `arrival` (each the scatterer or its mirror
/// image), so the total length is `|departure - r| + |arrival - r|` for a radar at `r`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathSpec {
    pub departure: [f64; 3],
    pub arrival: [f64; 3],
    /// sqrt(RCS) times the reflection coefficients along the path (signed), m.
    pub amplitude: f64,
    pub kind: PathKind,
    /// Index of the scatterer in the scene.
    pub scatterer: u32,
}

/// A scene: scatterers plus reflectors.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    scatterers: Vec<Scatterer>,
    walls: Vec<Wall>,
    floor: Option<Floor>,
}

fn sub2(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}
fn cross2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}
fn dot2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}
pub(crate) fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// Where a reflector's mirror sends a scatterer, and the specular point for a radar at `r`.
struct Bounce {
    image: [f64; 3],
    point: [f64; 3],
    reflection: f64,
    /// Wall index (None for the floor), so the legs ending on it are not blocked by it.
    wall: Option<usize>,
}

impl Scene {
    /// A scene from scatterers and walls; refuses non-finite geometry, negative RCS,
    /// reflection coefficients outside [-1, 1] and degenerate walls.
    pub fn new(scatterers: Vec<Scatterer>, walls: Vec<Wall>) -> Result<Self, SimError> {
        for s in &scatterers {
            if s.position.iter().any(|v| !v.is_finite()) {
                return Err(SimError::invalid(
                    "scatterers",
                    format!("position {:?} is not finite", s.position),
                ));
            }
            if !(s.rcs_m2.is_finite() && s.rcs_m2 >= 0.0) {
                return Err(SimError::invalid(
                    "scatterers",
                    format!("RCS {} m² must be finite and not negative", s.rcs_m2),
                ));
            }
        }
        if scatterers.len() > u32::MAX as usize {
            return Err(SimError::invalid("scatterers", "too many scatterers"));
        }
        for w in &walls {
            let finite = w.a.iter().chain(&w.b).chain([&w.z_min, &w.z_max]);
            if finite.into_iter().any(|v| !v.is_finite()) {
                return Err(SimError::invalid("walls", "wall geometry must be finite"));
            }
            if dot2(sub2(w.b, w.a), sub2(w.b, w.a)) < 1e-12 || w.z_max <= w.z_min {
                return Err(SimError::invalid(
                    "walls",
                    format!("wall {:?}-{:?} has no area", w.a, w.b),
                ));
            }
            if !(-1.0..=1.0).contains(&w.reflection) {
                return Err(SimError::invalid(
                    "walls",
                    format!("reflection coefficient {} is outside [-1, 1]", w.reflection),
                ));
            }
        }
        Ok(Self {
            scatterers,
            walls,
            floor: None,
        })
    }

    /// The same scene with a reflecting floor at height `z`.
    pub fn with_floor(mut self, z: f64, reflection: f64) -> Result<Self, SimError> {
        if !z.is_finite() {
            return Err(SimError::invalid("floor", "height must be finite"));
        }
        if !(-1.0..=1.0).contains(&reflection) {
            return Err(SimError::invalid(
                "floor",
                format!("reflection coefficient {reflection} is outside [-1, 1]"),
            ));
        }
        self.floor = Some(Floor { z, reflection });
        Ok(self)
    }

    pub fn scatterers(&self) -> &[Scatterer] {
        &self.scatterers
    }
    pub fn walls(&self) -> &[Wall] {
        &self.walls
    }
    pub fn floor(&self) -> Option<Floor> {
        self.floor
    }

    /// Whether the straight leg `p`→`q` crosses an opaque wall (other than `skip`).
    pub fn blocked(&self, p: [f64; 3], q: [f64; 3], skip: Option<usize>) -> bool {
        let d = [q[0] - p[0], q[1] - p[1]];
        self.walls.iter().enumerate().any(|(i, w)| {
            if !w.opaque || Some(i) == skip {
                return false;
            }
            let e = sub2(w.b, w.a);
            let denom = cross2(d, e);
            if denom.abs() < 1e-12 {
                return false;
            }
            let ap = sub2(w.a, [p[0], p[1]]);
            let t = cross2(ap, e) / denom;
            let s = cross2(ap, d) / denom;
            // Ends of the leg are excluded: a scatterer just in front of a face stays visible.
            if !(1e-6..=1.0 - 1e-6).contains(&t) || !(0.0..=1.0).contains(&s) {
                return false;
            }
            let z = p[2] + t * (q[2] - p[2]);
            (w.z_min..=w.z_max).contains(&z)
        })
    }

    /// Mirror `p` in reflector `i` (walls first, then the floor) and find the specular point
    /// for a radar at `r`; None when the two are not on the same side or the specular point
    /// misses the face.
    fn bounce(&self, i: usize, r: [f64; 3], p: [f64; 3]) -> Option<Bounce> {
        if let Some(w) = self.walls.get(i) {
            if w.reflection == 0.0 {
                return None;
            }
            let e = sub2(w.b, w.a);
            let len = dot2(e, e).sqrt();
            let n = [-e[1] / len, e[0] / len];
            let dr = dot2(sub2([r[0], r[1]], w.a), n);
            let dp = dot2(sub2([p[0], p[1]], w.a), n);
            if dr * dp <= 0.0 || dr.abs() < 1e-6 || dp.abs() < 1e-6 {
                return None;
            }
            let image = [p[0] - 2.0 * dp * n[0], p[1] - 2.0 * dp * n[1], p[2]];
            let t = dr / (dr + dp);
            let point = [
                r[0] + t * (image[0] - r[0]),
                r[1] + t * (image[1] - r[1]),
                r[2] + t * (image[2] - r[2]),
            ];
            let s = dot2(sub2([point[0], point[1]], w.a), e) / (len * len);
            if !(0.0..=1.0).contains(&s) || !(w.z_min..=w.z_max).contains(&point[2]) {
                return None;
            }
            return Some(Bounce {
                image,
                point,
                reflection: w.reflection,
                wall: Some(i),
            });
        }
        let f = self.floor.filter(|_| i == self.walls.len())?;
        let (hr, hp) = (r[2] - f.z, p[2] - f.z);
        if f.reflection == 0.0 || hr <= 1e-6 || hp <= 1e-6 {
            return None;
        }
        let image = [p[0], p[1], f.z - hp];
        let t = hr / (hr + hp);
        let point = [
            r[0] + t * (image[0] - r[0]),
            r[1] + t * (image[1] - r[1]),
            f.z,
        ];
        Some(Bounce {
            image,
            point,
            reflection: f.reflection,
            wall: None,
        })
    }

    /// Every propagation path for a radar at `r` no longer than `max_length_m`, in a
    /// deterministic order (scatterer by scatterer: direct, then per reflector the two mixed
    /// paths and the double bounce). `accept` sees each geometrically valid candidate before
    /// the (costlier) occlusion test and returns what to keep, or None to drop it; the
    /// scatterers are processed in parallel.
    pub fn paths<T: Send>(
        &self,
        r: [f64; 3],
        ghosts: bool,
        max_length_m: f64,
        accept: impl Fn(&PathSpec) -> Option<T> + Sync,
    ) -> Vec<T> {
        let n_reflectors = self.walls.len() + usize::from(self.floor.is_some());
        self.scatterers
            .par_iter()
            .enumerate()
            .flat_map_iter(|(idx, s)| {
                let mut out = Vec::new();
                let p = s.position;
                let d_direct = dist3(p, r);
                // Every ghost of p is at least as long as the direct path.
                if 2.0 * d_direct > max_length_m || s.rcs_m2 == 0.0 {
                    return out;
                }
                let sqrt_rcs = s.rcs_m2.sqrt();
                let mut direct_visible: Option<bool> = None;
                let direct = PathSpec {
                    departure: p,
                    arrival: p,
                    amplitude: sqrt_rcs,
                    kind: PathKind::Direct,
                    scatterer: idx as u32,
                };
                if let Some(t) = accept(&direct) {
                    let vis = !self.blocked(r, p, None);
                    direct_visible = Some(vis);
                    if vis {
                        out.push(t);
                    }
                }
                if !ghosts {
                    return out;
                }
                for i in 0..n_reflectors {
                    let Some(b) = self.bounce(i, r, p) else {
                        continue;
                    };
                    let d_image = dist3(b.image, r);
                    let mut bounce_visible: Option<bool> = None;
                    let visible_via = |bounce_visible: &mut Option<bool>| {
                        *bounce_visible.get_or_insert_with(|| {
                            !self.blocked(r, b.point, b.wall) && !self.blocked(b.point, p, b.wall)
                        })
                    };
                    if d_direct + d_image <= max_length_m {
                        for (departure, arrival) in [(p, b.image), (b.image, p)] {
                            let spec = PathSpec {
                                departure,
                                arrival,
                                amplitude: sqrt_rcs * b.reflection,
                                kind: PathKind::Mixed,
                                scatterer: idx as u32,
                            };
                            if let Some(t) = accept(&spec) {
                                let direct_ok = *direct_visible
                                    .get_or_insert_with(|| !self.blocked(r, p, None));
                                if direct_ok && visible_via(&mut bounce_visible) {
                                    out.push(t);
                                }
                            }
                        }
                    }
                    if 2.0 * d_image <= max_length_m {
                        let spec = PathSpec {
                            departure: b.image,
                            arrival: b.image,
                            amplitude: sqrt_rcs * b.reflection * b.reflection,
                            kind: PathKind::Double,
                            scatterer: idx as u32,
                        };
                        if let Some(t) = accept(&spec) {
                            if visible_via(&mut bounce_visible) {
                                out.push(t);
                            }
                        }
                    }
                }
                out
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall(a: [f64; 2], b: [f64; 2]) -> Wall {
        Wall {
            a,
            b,
            z_min: 0.0,
            z_max: 3.0,
            reflection: -0.5,
            opaque: true,
        }
    }

    #[test]
    fn image_method_gives_the_three_ghost_paths() {
        let scene = Scene::new(
            vec![Scatterer::new([4.0, 0.0, 1.0], 1.0)],
            vec![wall([0.0, 1.0], [10.0, 1.0])],
        )
        .unwrap();
        let r = [0.0, 0.0, 1.0];
        let paths = scene.paths(r, true, 100.0, |p| Some(*p));
        let kinds: Vec<_> = paths.iter().map(|p| p.kind).collect();
        assert_eq!(
            kinds,
            [
                PathKind::Direct,
                PathKind::Mixed,
                PathKind::Mixed,
                PathKind::Double
            ]
        );
        // image of (4, 0) in y = 1 is (4, 2)
        assert!((paths[3].departure[1] - 2.0).abs() < 1e-12);
        assert!((paths[3].amplitude - 0.25).abs() < 1e-12);
        let none = scene.paths(r, false, 100.0, |p| Some(*p));
        assert_eq!(none.len(), 1);
    }

    #[test]
    fn opaque_walls_hide_and_short_walls_do_not_reflect() {
        let hidden = Scene::new(
            vec![Scatterer::new([4.0, 0.0, 1.0], 1.0)],
            vec![wall([2.0, -1.0], [2.0, 1.0])],
        )
        .unwrap();
        assert!(hidden
            .paths([0.0, 0.0, 1.0], true, 100.0, |p| Some(*p))
            .is_empty());
        // The specular point on y = 1 is at x = 2, beyond this wall's end at x = 1.
        let short = Scene::new(
            vec![Scatterer::new([4.0, 0.0, 1.0], 1.0)],
            vec![wall([0.0, 1.0], [1.0, 1.0])],
        )
        .unwrap();
        assert_eq!(
            short
                .paths([0.0, 0.0, 1.0], true, 100.0, |p| Some(*p))
                .len(),
            1
        );
    }

    #[test]
    fn floor_image_is_below_the_floor() {
        let scene = Scene::new(vec![Scatterer::new([4.0, 0.0, 1.0], 1.0)], vec![])
            .unwrap()
            .with_floor(0.0, -0.3)
            .unwrap();
        let paths = scene.paths([0.0, 0.0, 0.5], true, 100.0, |p| Some(*p));
        assert_eq!(paths.len(), 4);
        assert!((paths[3].departure[2] + 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_scenes_are_refused() {
        assert!(Scene::new(vec![Scatterer::new([f64::NAN, 0.0, 0.0], 1.0)], vec![]).is_err());
        assert!(Scene::new(vec![Scatterer::new([0.0, 0.0, 0.0], -1.0)], vec![]).is_err());
        let mut w = wall([0.0, 0.0], [1.0, 0.0]);
        w.reflection = 2.0;
        assert!(Scene::new(vec![], vec![w]).is_err());
        assert!(Scene::new(vec![], vec![wall([1.0, 1.0], [1.0, 1.0])]).is_err());
    }
}
