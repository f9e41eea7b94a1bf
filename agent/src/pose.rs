//! Camera poses and the pinhole model, with the AOS `M3x4` convention converted at the edge.
//!
//! Inside: the mission ENU frame (x east, y north, z up); a camera pose is the camera-to-world
//! `Isometry3`, the camera frame being computer-vision style (x right, y down, z forward).
//! AOS files: world x = east, y = south, z = down, and `M3x4 = [R|t]` maps world to camera.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// ENU <-> AOS world: flip y and z.
fn flip() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// Camera-to-world pose in the mission frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose(pub Isometry3<f64>);

impl CameraPose {
    /// A camera at `position` looking straight down, the image's up (-y) pointing along
    /// `heading` (radians clockwise from north), then tilted by small `roll` and `pitch`.
    pub fn nadir(position: Vector3<f64>, heading: f64, roll: f64, pitch: f64) -> CameraPose {
        // Camera axes at heading 0: x east, y south, z down.
        let base = Rotation3::from_matrix_unchecked(Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0));
        let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), -heading);
        let tilt = Rotation3::from_euler_angles(roll, pitch, 0.0);
        let r = yaw * base * tilt;
        CameraPose(Isometry3::from_parts(Translation3::from(position), UnitQuaternion::from_rotation_matrix(&r)))
    }

    pub fn position(&self) -> Vector3<f64> {
        self.0.translation.vector
    }

    /// The AOS world-to-camera `[R|t]`, rows of 4.
    pub fn to_aos_m3x4(&self) -> [[f64; 4]; 3] {
        let r_cw = self.0.rotation.to_rotation_matrix().into_inner();
        let r = r_cw.transpose() * flip();
        let t = -(r_cw.transpose() * self.position());
        let mut m = [[0.0; 4]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            *row = [r[(i, 0)], r[(i, 1)], r[(i, 2)], t[i]];
        }
        m
    }

    /// Why an AOS `M3x4` is not a camera pose, if it is not: a value not finite, or a left
    /// 3x3 block that is no rotation (its rows not orthonormal to within 1e-3, or a
    /// reflection). Recorded files are within 3e-7 of a rotation; [`Self::from_aos_m3x4`]
    /// would turn anything into one, silently.
    pub fn aos_m3x4_problem(m: &[[f64; 4]; 3]) -> Option<String> {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return Some("a value is not a finite number".into());
        }
        let r = Matrix3::from_fn(|i, j| m[i][j]);
        let off = (r * r.transpose() - Matrix3::identity()).abs().max();
        if off > 1e-3 {
            return Some(format!("the rotation part is not orthonormal (R Rt deviates from I by {off:.3})"));
        }
        (r.determinant() < 0.0).then(|| "the rotation part is a reflection (determinant -1)".into())
    }

    /// From an AOS `M3x4`; the rotation is re-orthonormalised (files carry 9 digits).
    pub fn from_aos_m3x4(m: &[[f64; 4]; 3]) -> CameraPose {
        let r = Matrix3::from_fn(|i, j| m[i][j]);
        let t = Vector3::new(m[0][3], m[1][3], m[2][3]);
        // p_cam = R p_aos + t = R F p_enu + t  =>  R_cw = (R F)^T, c = -R_cw t.
        let r_wc = r * flip();
        // Nearest rotation by SVD (nalgebra's iterative `from_matrix` starts at the identity and
        // can settle on a wrong rotation for the near-180-degree flips a nadir camera has).
        let svd = r_wc.transpose().svd(true, true);
        let (u, vt) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
        let mut ortho = u * vt;
        if ortho.determinant() < 0.0 {
            ortho = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0)) * vt;
        }
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(ortho));
        let c = -(rot * t);
        CameraPose(Isometry3::from_parts(Translation3::from(c), rot))
    }

    /// World point into camera coordinates.
    #[inline]
    pub fn to_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        self.0.inverse_transform_point(p)
    }
}

/// Square pinhole camera after undistortion: fx = fy = size / f_factor, principal point at the
/// centre; fov = 2 atan(f_factor / 2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub size: u32,
    pub f_factor: f64,
}

impl Pinhole {
    /// The authors' FLIR Vue Pro after undistortion: 512 px, 50.815 degrees.
    pub const FLIR_VUE_PRO: Pinhole = Pinhole { size: 512, f_factor: 0.95 };

    pub fn focal(&self) -> f64 {
        f64::from(self.size) / self.f_factor
    }

    pub fn fov(&self) -> f64 {
        2.0 * (self.f_factor / 2.0).atan()
    }

    /// Pixel coordinates (u right, v down; pixel i spans [i, i+1)) of a camera-frame point in
    /// front of the camera.
    #[inline]
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        if p.z <= 1e-6 {
            return None;
        }
        let (f, c) = (self.focal(), f64::from(self.size) / 2.0);
        Some((c + f * p.x / p.z, c + f * p.y / p.z))
    }

    /// Horizontal box `(x0, y0, x1, y1)` holding everything this view sees between heights
    /// `z_a` and `z_b`: its four corner rays met at both heights. `None` when a corner ray does
    /// not point down (the view reaches the horizon).
    pub fn footprint(&self, pose: &CameraPose, z_a: f64, z_b: f64) -> Option<(f64, f64, f64, f64)> {
        let c = pose.position();
        let s = f64::from(self.size);
        let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (u, v) in [(0.0, 0.0), (s, 0.0), (0.0, s), (s, s)] {
            let d = pose.0.rotation * self.ray(u, v);
            if d.z >= -1e-3 {
                return None;
            }
            for z in [z_a, z_b] {
                let p = c + d * ((z - c.z) / d.z);
                x0 = x0.min(p.x);
                y0 = y0.min(p.y);
                x1 = x1.max(p.x);
                y1 = y1.max(p.y);
            }
        }
        Some((x0, y0, x1, y1))
    }

    /// Camera-frame direction (unnormalised, z = 1) through pixel coordinates (u, v).
    #[inline]
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let (f, c) = (self.focal(), f64::from(self.size) / 2.0);
        Vector3::new((u - c) / f, (v - c) / f, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn footprint_of_a_nadir_view() {
        let cam = CameraPose::nadir(Vector3::new(10.0, 20.0, 35.0), 0.0, 0.0, 0.0);
        let pin = Pinhole::FLIR_VUE_PRO;
        let (x0, y0, x1, y1) = pin.footprint(&cam, 0.0, 35.0).unwrap();
        // Half-width at the ground: 35 m * tan(fov / 2) = 35 * 0.475.
        assert!((x1 - x0 - 2.0 * 35.0 * 0.475).abs() < 1e-9 && (y1 - y0 - (x1 - x0)).abs() < 1e-9);
        assert!((x0 + x1) / 2.0 - 10.0 < 1e-9 && ((y0 + y1) / 2.0 - 20.0).abs() < 1e-9);
        let sideways = CameraPose::nadir(Vector3::new(0.0, 0.0, 35.0), 0.0, 1.4, 0.0);
        assert!(pin.footprint(&sideways, 0.0, 0.0).is_none(), "a view reaching the horizon has no box");
    }

    #[test]
    fn fov_matches_the_data_readme() {
        assert!((Pinhole::FLIR_VUE_PRO.fov().to_degrees() - 50.815436).abs() < 1e-5);
        assert!((Pinhole { size: 512, f_factor: 0.79 }.fov().to_degrees() - 43.108040).abs() < 1e-5);
    }

    #[test]
    fn nadir_camera_sees_north_up() {
        let cam = CameraPose::nadir(Vector3::new(0.0, 0.0, 35.0), 0.0, 0.0, 0.0);
        let pin = Pinhole::FLIR_VUE_PRO;
        let (u, v) = pin.project(&cam.to_camera(&Point3::new(0.0, 0.0, 0.0))).unwrap();
        assert!((u - 256.0).abs() < 1e-9 && (v - 256.0).abs() < 1e-9);
        let (u, v) = pin.project(&cam.to_camera(&Point3::new(5.0, 10.0, 0.0))).unwrap();
        assert!(u > 256.0 && v < 256.0, "east is right, north is up: {u} {v}");
        // Heading east: north now points left in the image.
        let east = CameraPose::nadir(Vector3::new(0.0, 0.0, 35.0), std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        let (u, _) = pin.project(&east.to_camera(&Point3::new(0.0, 10.0, 0.0))).unwrap();
        assert!(u < 256.0, "{u}");
    }

    #[test]
    fn a_matrix_that_is_no_camera_pose_is_named() {
        let good = CameraPose::nadir(Vector3::new(12.0, -3.0, 35.0), 0.7, 0.02, -0.03).to_aos_m3x4();
        assert_eq!(CameraPose::aos_m3x4_problem(&good), None);
        let zeros = [[0.0; 4]; 3];
        assert!(CameraPose::aos_m3x4_problem(&zeros).unwrap().contains("orthonormal"));
        let mut scaled = good;
        scaled[1].iter_mut().take(3).for_each(|v| *v *= 1.01);
        assert!(CameraPose::aos_m3x4_problem(&scaled).unwrap().contains("orthonormal"));
        let mut mirrored = good;
        mirrored[2].iter_mut().take(3).for_each(|v| *v = -*v);
        assert!(CameraPose::aos_m3x4_problem(&mirrored).unwrap().contains("reflection"));
        let mut nan = good;
        nan[0][3] = f64::NAN;
        assert!(CameraPose::aos_m3x4_problem(&nan).unwrap().contains("finite"));
    }

    #[test]
    fn aos_round_trip_and_real_f6_pose() {
        let cam = CameraPose::nadir(Vector3::new(12.0, -3.0, 35.0), 0.7, 0.02, -0.03);
        let back = CameraPose::from_aos_m3x4(&cam.to_aos_m3x4());
        assert!((back.position() - cam.position()).norm() < 1e-9);
        assert!(back.0.rotation.angle_to(&cam.0.rotation) < 1e-9);
        // F6 line 1, first frame: ~35.7 m above the z = 0 ground plane, looking down.
        let m = [
            [-0.830037475, -0.556614637, -0.034899503, 14.7259197],
            [0.556932628, -0.823961854, -0.104464792, 7.62598944],
            [0.0293907747, -0.106146365, 0.993916094, 35.677639],
        ];
        let f6 = CameraPose::from_aos_m3x4(&m);
        assert!((f6.position().z - 35.0).abs() < 1.5, "{:?}", f6.position());
        let down = f6.0.rotation * Vector3::z();
        assert!(down.z < -0.99, "optical axis points down: {down:?}");
        // open_field, K = 45, first entry: 312 m up (AOS z = -312), heading about 6 degrees.
        let of = [
            [0.9945218953682733, -0.10452846326765342, -0.0, -3.1725731711559653],
            [0.10452846326765342, 0.9945218953682733, 0.0, 14.66177421312209],
            [0.0, -0.0, 1.0, 312.23864195287615],
        ];
        let p = CameraPose::from_aos_m3x4(&of);
        assert!((p.position().z - 312.2386).abs() < 1e-3, "{:?}", p.position());
        // c_aos = -R^T t = (-1.62, -14.91, -312.24); ENU flips y and z.
        assert!(
            (p.position().x - 1.6226).abs() < 1e-3 && (p.position().y - 14.9131).abs() < 1e-3,
            "{:?}",
            p.position()
        );
        let back = p.to_aos_m3x4();
        for (r, row) in back.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - of[r][c]).abs() < 1e-9, "M3x4[{r}][{c}] {v} vs {}", of[r][c]);
            }
        }
    }
}
