//! Trajectories as functions of time in the scenario's local frame
//! (north, east on the origin's tangent plane; up = ellipsoidal height above the origin).
//!
//! Only positions are defined here; velocities, accelerations and attitude are derived
//! from them numerically in [`crate::kinematics`], so every trajectory kind gets a
//! consistent attitude (including the bank of a coordinated turn) for free.

use std::f64::consts::TAU;

use nalgebra::{Vector2, Vector3};

use crate::scenario::{TrajectorySpec, TurnDirection};

/// One piece of a horizontal path.
#[derive(Clone, Debug)]
enum Segment {
    /// Straight line from `start` along unit `dir`.
    Line {
        start: Vector2<f64>,
        dir: Vector2<f64>,
        length_m: f64,
    },
    /// Circular arc; the vehicle's bearing from `centre` grows with distance when `sign`
    /// is +1 (a right turn, since bearings grow clockwise seen from above).
    Arc {
        centre: Vector2<f64>,
        radius_m: f64,
        start_bearing_rad: f64,
        sign: f64,
        length_m: f64,
    },
}

impl Segment {
    fn length(&self) -> f64 {
        match self {
            Self::Line { length_m, .. } | Self::Arc { length_m, .. } => *length_m,
        }
    }

    /// Position and unit tangent at distance `d` along the segment (may run past the ends).
    fn at(&self, d: f64) -> (Vector2<f64>, Vector2<f64>) {
        match self {
            Self::Line { start, dir, .. } => (start + dir * d, *dir),
            Self::Arc {
                centre,
                radius_m,
                start_bearing_rad,
                sign,
                ..
            } => {
                let b = start_bearing_rad + sign * d / radius_m;
                let radial = Vector2::new(b.cos(), b.sin());
                (
                    centre + radial * *radius_m,
                    Vector2::new(-b.sin(), b.cos()) * *sign,
                )
            }
        }
    }
}

/// A horizontal path flown at a speed, with heights interpolated along it.
#[derive(Clone, Debug)]
struct Path {
    segments: Vec<Segment>,
    /// (distance, height) knots, distance increasing; heights held beyond the ends.
    heights: Vec<(f64, f64)>,
}

impl Path {
    fn at(&self, s: f64) -> (Vector2<f64>, Vector2<f64>) {
        let mut rest = s;
        if rest <= 0.0 {
            let (p, t) = self.segments[0].at(0.0);
            return (p + t * rest, t);
        }
        for (i, seg) in self.segments.iter().enumerate() {
            let last = i + 1 == self.segments.len();
            if rest <= seg.length() || last {
                if last && rest > seg.length() && matches!(seg, Segment::Line { .. }) {
                    return seg.at(rest);
                }
                if last && rest > seg.length() {
                    // Past the end of a final arc: continue straight along its end tangent.
                    let (p, t) = seg.at(seg.length());
                    return (p + t * (rest - seg.length()), t);
                }
                return seg.at(rest);
            }
            rest -= seg.length();
        }
        unreachable_tail(&self.segments)
    }

    fn height(&self, s: f64) -> f64 {
        let k = &self.heights;
        if s <= k[0].0 {
            return k[0].1;
        }
        for w in k.windows(2) {
            if s <= w[1].0 {
                let f = if w[1].0 > w[0].0 {
                    (s - w[0].0) / (w[1].0 - w[0].0)
                } else {
                    1.0
                };
                return w[0].1 + f * (w[1].1 - w[0].1);
            }
        }
        k[k.len() - 1].1
    }
}

fn unreachable_tail(segments: &[Segment]) -> (Vector2<f64>, Vector2<f64>) {
    // Only reached for an empty path, which the constructors never build.
    segments
        .last()
        .map_or((Vector2::zeros(), Vector2::x()), |s| s.at(s.length()))
}

fn course_vec(course_deg: f64) -> Vector2<f64> {
    let c = course_deg.to_radians();
    Vector2::new(c.cos(), c.sin())
}

fn sign(direction: TurnDirection) -> f64 {
    match direction {
        TurnDirection::Cw => 1.0,
        TurnDirection::Ccw => -1.0,
    }
}

/// Long enough that an orbit never ends within a simulation: 10 000 turns.
const ORBIT_TURNS: f64 = 1.0e4;

/// A trajectory ready to evaluate.
#[derive(Clone, Debug)]
pub struct Trajectory {
    kind: Kind,
}

#[derive(Clone, Debug)]
enum Kind {
    Static(Vector3<f64>),
    Path {
        path: Path,
        speed_mps: f64,
    },
    Takeoff {
        start: Vector3<f64>,
        dir: Vector2<f64>,
        accel: f64,
        v_rot: f64,
        climb_rad: f64,
        level_off_m: f64,
    },
    Vertical {
        start: Vector3<f64>,
        climb_rate: f64,
        climb_h: f64,
        dir: Vector2<f64>,
        accel: f64,
        v_max: f64,
        yaw_rad: f64,
    },
    Follow {
        leader: Box<Trajectory>,
        offset_fru_m: Vector3<f64>,
    },
}

impl Trajectory {
    /// Builds a trajectory; `leader` resolves a `follow` (the caller checked it exists).
    pub fn new(spec: &TrajectorySpec, leader: Option<&Trajectory>) -> Self {
        let kind = match spec {
            TrajectorySpec::Static { position_m } => Kind::Static(Vector3::from(*position_m)),
            TrajectorySpec::LevelPass {
                start_m,
                course_deg,
                speed_mps,
            } => Kind::Path {
                path: Path {
                    segments: vec![Segment::Line {
                        start: Vector2::new(start_m[0], start_m[1]),
                        dir: course_vec(*course_deg),
                        length_m: f64::INFINITY,
                    }],
                    heights: vec![(0.0, start_m[2])],
                },
                speed_mps: *speed_mps,
            },
            TrajectorySpec::Orbit {
                centre_m,
                radius_m,
                speed_mps,
                direction,
                start_bearing_deg,
            } => Kind::Path {
                path: Path {
                    segments: vec![Segment::Arc {
                        centre: Vector2::new(centre_m[0], centre_m[1]),
                        radius_m: *radius_m,
                        start_bearing_rad: start_bearing_deg.to_radians(),
                        sign: sign(*direction),
                        length_m: ORBIT_TURNS * TAU * radius_m,
                    }],
                    heights: vec![(0.0, centre_m[2])],
                },
                speed_mps: *speed_mps,
            },
            TrajectorySpec::ApproachOrbit {
                centre_m,
                radius_m,
                speed_mps,
                direction,
                approach_course_deg,
                approach_length_m,
            } => {
                let dir = course_vec(*approach_course_deg);
                let sg = sign(*direction);
                // On the circle the tangent is sign·(−sin b, cos b); solve for the bearing b
                // of the join point whose tangent is the approach direction.
                let join_bearing =
                    approach_course_deg.to_radians() - sg * std::f64::consts::FRAC_PI_2;
                let centre = Vector2::new(centre_m[0], centre_m[1]);
                let join =
                    centre + Vector2::new(join_bearing.cos(), join_bearing.sin()) * *radius_m;
                Kind::Path {
                    path: Path {
                        segments: vec![
                            Segment::Line {
                                start: join - dir * *approach_length_m,
                                dir,
                                length_m: *approach_length_m,
                            },
                            Segment::Arc {
                                centre,
                                radius_m: *radius_m,
                                start_bearing_rad: join_bearing,
                                sign: sg,
                                length_m: ORBIT_TURNS * TAU * radius_m,
                            },
                        ],
                        heights: vec![(0.0, centre_m[2])],
                    },
                    speed_mps: *speed_mps,
                }
            }
            TrajectorySpec::FigureEight {
                centre_m,
                radius_m,
                speed_mps,
                course_deg,
            } => {
                let dir = course_vec(*course_deg);
                let right = Vector2::new(-dir.y, dir.x);
                let c0 = Vector2::new(centre_m[0], centre_m[1]);
                let r = *radius_m;
                // Right loop (centre to the right of the crossing), then left loop.
                let bearing_from_right_centre = (-right.y).atan2(-right.x);
                let bearing_from_left_centre = right.y.atan2(right.x);
                let mut segments = Vec::new();
                for _ in 0..2000 {
                    segments.push(Segment::Arc {
                        centre: c0 + right * r,
                        radius_m: r,
                        start_bearing_rad: bearing_from_right_centre,
                        sign: 1.0,
                        length_m: TAU * r,
                    });
                    segments.push(Segment::Arc {
                        centre: c0 - right * r,
                        radius_m: r,
                        start_bearing_rad: bearing_from_left_centre,
                        sign: -1.0,
                        length_m: TAU * r,
                    });
                }
                Kind::Path {
                    path: Path {
                        segments,
                        heights: vec![(0.0, centre_m[2])],
                    },
                    speed_mps: *speed_mps,
                }
            }
            TrajectorySpec::Waypoints {
                points_m,
                speed_mps,
                turn_radius_m,
            } => Kind::Path {
                path: waypoint_path(points_m, *turn_radius_m),
                speed_mps: *speed_mps,
            },
            TrajectorySpec::TakeoffRoll {
                start_m,
                course_deg,
                accel_mps2,
                rotate_speed_mps,
                climb_deg,
                level_off_m,
            } => Kind::Takeoff {
                start: Vector3::from(*start_m),
                dir: course_vec(*course_deg),
                accel: *accel_mps2,
                v_rot: *rotate_speed_mps,
                climb_rad: climb_deg.to_radians(),
                level_off_m: *level_off_m,
            },
            TrajectorySpec::VerticalTakeoff {
                start_m,
                climb_rate_mps,
                climb_height_m,
                egress_course_deg,
                egress_accel_mps2,
                egress_speed_mps,
                yaw_deg,
            } => Kind::Vertical {
                start: Vector3::from(*start_m),
                climb_rate: *climb_rate_mps,
                climb_h: *climb_height_m,
                dir: course_vec(*egress_course_deg),
                accel: *egress_accel_mps2,
                v_max: *egress_speed_mps,
                yaw_rad: yaw_deg.unwrap_or(*egress_course_deg).to_radians(),
            },
            TrajectorySpec::Follow { offset_m, .. } => match leader {
                Some(l) => Kind::Follow {
                    leader: Box::new(l.clone()),
                    offset_fru_m: Vector3::from(*offset_m),
                },
                None => Kind::Static(Vector3::from(*offset_m)),
            },
        };
        Self { kind }
    }

    /// Local (north, east, up) position at `t_s` seconds after the start.
    pub fn position_m(&self, t_s: f64) -> Vector3<f64> {
        match &self.kind {
            Kind::Static(p) => *p,
            Kind::Path { path, speed_mps } => {
                let s = speed_mps * t_s;
                let (p, _) = path.at(s);
                Vector3::new(p.x, p.y, path.height(s))
            }
            Kind::Takeoff { start, dir, .. } => {
                let (s, up) = self.takeoff_progress(t_s);
                Vector3::new(start.x + dir.x * s, start.y + dir.y * s, start.z + up)
            }
            Kind::Vertical {
                start,
                climb_rate,
                climb_h,
                dir,
                accel,
                v_max,
                ..
            } => {
                let t_climb = climb_h / climb_rate;
                let up = (climb_rate * t_s.max(0.0)).min(*climb_h);
                let tau = (t_s - t_climb).max(0.0);
                let t_acc = v_max / accel;
                let s = if tau < t_acc {
                    0.5 * accel * tau * tau
                } else {
                    0.5 * accel * t_acc * t_acc + v_max * (tau - t_acc)
                };
                Vector3::new(start.x + dir.x * s, start.y + dir.y * s, start.z + up)
            }
            Kind::Follow {
                leader,
                offset_fru_m,
            } => {
                let p = leader.position_m(t_s);
                let c = leader.heading_hint_rad(t_s);
                let (sc, cc) = c.sin_cos();
                let north = offset_fru_m.x * cc - offset_fru_m.y * sc;
                let east = offset_fru_m.x * sc + offset_fru_m.y * cc;
                Vector3::new(p.x + north, p.y + east, p.z + offset_fru_m.z)
            }
        }
    }

    /// Distance along the runway and height above the start of a take-off roll.
    fn takeoff_progress(&self, t_s: f64) -> (f64, f64) {
        let Kind::Takeoff {
            accel,
            v_rot,
            climb_rad,
            level_off_m,
            ..
        } = &self.kind
        else {
            return (0.0, 0.0);
        };
        let t = t_s.max(0.0);
        let t_rot = v_rot / accel;
        if t <= t_rot {
            return (0.5 * accel * t * t, 0.0);
        }
        let s_rot = 0.5 * accel * t_rot * t_rot;
        let climb_rate = v_rot * climb_rad.sin();
        let t_climb = if climb_rate > 0.0 {
            level_off_m / climb_rate
        } else {
            0.0
        };
        let tau = t - t_rot;
        if tau <= t_climb {
            (s_rot + v_rot * climb_rad.cos() * tau, climb_rate * tau)
        } else {
            (
                s_rot + v_rot * climb_rad.cos() * t_climb + v_rot * (tau - t_climb),
                *level_off_m,
            )
        }
    }

    /// The direction the vehicle "means" to face at `t_s`, radians from north: the path
    /// tangent, the runway, or a rotary's commanded yaw. Used where the velocity is too
    /// small to define a heading.
    pub fn heading_hint_rad(&self, t_s: f64) -> f64 {
        match &self.kind {
            Kind::Static(_) => 0.0,
            Kind::Path { path, speed_mps } => {
                let (_, tangent) = path.at(speed_mps * t_s);
                tangent.y.atan2(tangent.x)
            }
            Kind::Takeoff { dir, .. } => dir.y.atan2(dir.x),
            Kind::Vertical { yaw_rad, .. } => *yaw_rad,
            Kind::Follow { leader, .. } => leader.heading_hint_rad(t_s),
        }
    }

    /// Seconds since lift-off, or `None` while on the wheels (a take-off roll before
    /// rotation). Vehicles that never touch the ground have been airborne forever.
    pub fn airborne_for_s(&self, t_s: f64) -> Option<f64> {
        match &self.kind {
            Kind::Takeoff { accel, v_rot, .. } => {
                let since = t_s - v_rot / accel;
                (since > 0.0).then_some(since)
            }
            _ => Some(f64::INFINITY),
        }
    }

    /// Whether the heading is commanded (rotary yaw) rather than following the path.
    pub fn commanded_yaw(&self) -> bool {
        matches!(self.kind, Kind::Vertical { .. })
    }
}

/// Straight legs with circular fillets of `radius` at the interior corners (shrunk where
/// the legs are too short to fit them).
fn waypoint_path(points: &[[f64; 3]], radius: f64) -> Path {
    let p2: Vec<Vector2<f64>> = points.iter().map(|p| Vector2::new(p[0], p[1])).collect();
    let mut segments = Vec::new();
    let mut heights = Vec::new();
    let mut s = 0.0;
    let mut cursor = p2[0];
    heights.push((0.0, points[0][2]));
    for i in 1..p2.len() {
        let leg = p2[i] - p2[i - 1];
        let dir = leg.normalize();
        let is_corner = i + 1 < p2.len();
        let mut end = p2[i];
        let mut arc = None;
        if is_corner && radius > 0.0 {
            let next = (p2[i + 1] - p2[i]).normalize();
            let cross = dir.x * next.y - dir.y * next.x;
            let turn = cross.atan2(dir.dot(&next));
            if turn.abs() > 1e-6 {
                let max_cut = 0.5 * leg.norm().min((p2[i + 1] - p2[i]).norm());
                let r = radius.min(max_cut / (turn.abs() / 2.0).tan());
                let cut = r * (turn.abs() / 2.0).tan();
                end = p2[i] - dir * cut;
                let sg = turn.signum();
                let right = Vector2::new(-dir.y, dir.x);
                let centre = end + right * (sg * r);
                let radial = end - centre;
                arc = Some(Segment::Arc {
                    centre,
                    radius_m: r,
                    start_bearing_rad: radial.y.atan2(radial.x),
                    sign: sg,
                    length_m: r * turn.abs(),
                });
            }
        }
        let length = (end - cursor).norm();
        segments.push(Segment::Line {
            start: cursor,
            dir,
            length_m: length,
        });
        s += length;
        heights.push((s, points[i][2]));
        if let Some(a) = arc {
            let l = a.length();
            let (exit, _) = a.at(l);
            segments.push(a);
            s += l;
            heights.push((s, points[i][2]));
            cursor = exit;
        } else {
            cursor = end;
        }
    }
    Path { segments, heights }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn speed_at(t: &Trajectory, time: f64) -> f64 {
        let h = 1e-3;
        (t.position_m(time + h) - t.position_m(time - h)).norm() / (2.0 * h)
    }

    #[test]
    fn approach_orbit_is_continuous_and_constant_speed() {
        let spec = TrajectorySpec::ApproachOrbit {
            centre_m: [0.0, 0.0, 200.0],
            radius_m: 500.0,
            speed_mps: 25.0,
            direction: TurnDirection::Cw,
            approach_course_deg: 30.0,
            approach_length_m: 1000.0,
        };
        let t = Trajectory::new(&spec, None);
        for k in 0..200 {
            let time = k as f64 * 0.5;
            assert!((speed_at(&t, time) - 25.0).abs() < 1e-3, "t={time}");
        }
        // After the join the vehicle stays on the circle.
        for time in [45.0, 100.0, 300.0] {
            let p = t.position_m(time);
            assert!((p.x.hypot(p.y) - 500.0).abs() < 1e-6);
        }
    }

    #[test]
    fn waypoints_with_fillets_are_smooth_and_hit_the_end() {
        let spec = TrajectorySpec::Waypoints {
            points_m: vec![
                [0.0, 0.0, 100.0],
                [1000.0, 0.0, 100.0],
                [1000.0, 1000.0, 200.0],
            ],
            speed_mps: 20.0,
            turn_radius_m: 150.0,
        };
        let t = Trajectory::new(&spec, None);
        for k in 0..1000 {
            let time = k as f64 * 0.1;
            assert!((speed_at(&t, time) - 20.0).abs() < 0.2, "t={time}");
        }
        let len = 850.0 + 150.0 * std::f64::consts::FRAC_PI_2 + 850.0;
        let end = t.position_m(len / 20.0);
        assert!(
            (end - Vector3::new(1000.0, 1000.0, 200.0)).norm() < 1e-6,
            "{end}"
        );
    }

    #[test]
    fn figure_eight_returns_to_the_crossing() {
        let spec = TrajectorySpec::FigureEight {
            centre_m: [0.0, 0.0, 150.0],
            radius_m: 300.0,
            speed_mps: 20.0,
            course_deg: 45.0,
        };
        let t = Trajectory::new(&spec, None);
        let lap = 2.0 * TAU * 300.0 / 20.0;
        for k in 0..4 {
            let p = t.position_m(k as f64 * lap / 2.0);
            assert!(p.x.hypot(p.y) < 1e-6, "{p}");
        }
        assert!((speed_at(&t, lap / 2.0) - 20.0).abs() < 1e-3);
    }
}
