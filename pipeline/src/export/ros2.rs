//! ROS 2 launch file (XML): one `tf2_ros` `static_transform_publisher` per transform.
//!
//! Conventions: ROS units (REP 103), translations in metres (the calibration's mm / 1000),
//! rotations as unit quaternions `qx qy qz qw`. For each plane `P` the publisher gives
//! `L_T_img(0, 0)`: parent the left flange's frame id, child the plane's frame id (MAP.toml
//! `left.frame_id`, `planes.P.frame_id`; defaults `left_flange`, `trus_sagittal`,
//! `trus_transverse`). The plane's frame has its origin at the centre of pixel (0, 0), x along
//! the image columns (u) and y along the rows (v); TF carries no scale, so a pixel `(u, v)` is at
//! `(u * sx, v * sy, 0)` in that frame with the spacing in metres per pixel, given beside each
//! node as the launch arguments `<frame>_spacing_m` (`sx sy`). The transforms hold at the motor
//! zero (`d_p = 0`, `theta = 0`); the probe's kinematics (`v_p`, `n`, `c0`) are in
//! calibration.json. The needle tip `P_t(0)` is published as frame `needle_tip` under the right
//! flange (translation only).

use nalgebra::{Matrix3, UnitQuaternion};
use truscal_geometry::frames::nearest_rotation;

use super::{num, Loaded};
use crate::import::map::ImportMap;

fn node(name: &str, parent: &str, child: &str, t_mm: [f64; 3], q: [f64; 4]) -> String {
    format!(
        "  <node pkg=\"tf2_ros\" exec=\"static_transform_publisher\" name=\"{name}\"\n        \
         args=\"--x {} --y {} --z {} --qx {} --qy {} --qz {} --qw {} --frame-id {parent} --child-frame-id {child}\"/>\n",
        num(t_mm[0] / 1000.0),
        num(t_mm[1] / 1000.0),
        num(t_mm[2] / 1000.0),
        num(q[0]),
        num(q[1]),
        num(q[2]),
        num(q[3]),
    )
}

/// The launch file's text.
pub fn launch_xml(cal: &Loaded, map: &ImportMap) -> String {
    let left = map.flange_frame_id(true);
    let right = map.flange_frame_id(false);
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n<!-- truscal export to ros2: static transforms of a calibration (metres, quaternions qx qy qz qw).\n     \
         Image planes: origin at the centre of pixel (0, 0), x along u, y along v; pixel (u, v) is at (u*sx, v*sy, 0),\n     \
         spacing in the <frame>_spacing_m arguments. Valid at d_p = 0, theta = 0. -->\n<launch>\n",
    );
    s += &format!(
        "  <!-- from {} -->\n",
        super::xml_comment(&cal.path.display().to_string())
    );
    for (plane, rows, [sx, sy]) in cal.planes() {
        let pm = map.plane(if plane == "S" {
            truscal_geometry::Plane::S
        } else {
            truscal_geometry::Plane::T
        });
        let child = pm.frame_id.clone().unwrap_or_else(|| {
            if plane == "S" {
                "trus_sagittal"
            } else {
                "trus_transverse"
            }
            .to_string()
        });
        let r = nearest_rotation(&Matrix3::from_fn(|i, j| rows[i][j]));
        let q = UnitQuaternion::from_rotation_matrix(&r);
        let q = if q.w < 0.0 {
            -*q.quaternion()
        } else {
            *q.quaternion()
        };
        s += &format!(
            "  <arg name=\"{child}_spacing_m\" default=\"{} {}\" description=\"pixel spacing sx sy of plane {plane}, m/px\"/>\n",
            num(sx / 1000.0),
            num(sy / 1000.0)
        );
        s += &node(
            &format!("truscal_{}", child),
            &left,
            &child,
            [rows[0][3], rows[1][3], rows[2][3]],
            [q.i, q.j, q.k, q.w],
        );
    }
    let tip = cal.json.needle.tip_mm;
    s += &node(
        "truscal_needle_tip",
        &right,
        "needle_tip",
        tip,
        [0.0, 0.0, 0.0, 1.0],
    );
    s += "</launch>\n";
    s
}
