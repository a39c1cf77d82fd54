//! TF lookups: the transform `parent_T_child` from the `/tf` and `/tf_static` messages of a
//! recording, through a chain of frames where needed (both frames below a common ancestor).
//!
//! Each edge holds its samples in time order; static edges hold one. The chain is sampled at
//! every time one of its moving edges has a sample, each edge taken at its latest sample at or
//! before that time (a zero-order hold: the robot is still where it matters).

use std::collections::HashMap;

use nalgebra::Isometry3;

use super::recording::PoseSample;

/// The transforms seen, by child frame id: the parent and the samples `parent_T_child` (mm).
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    edges: HashMap<String, (String, Vec<PoseSample>, bool)>,
}

impl TfBuffer {
    /// Adds `parent_T_child` at `t_s` (`is_static`: from `/tf_static`).
    pub fn add(&mut self, parent: &str, child: &str, t_s: f64, pose: Isometry3<f64>, is_static: bool) {
        let e = self
            .edges
            .entry(child.to_string())
            .or_insert_with(|| (parent.to_string(), Vec::new(), is_static));
        if e.0 != parent {
            // A frame re-parented: keep the latest parent (TF itself allows one parent).
            *e = (parent.to_string(), Vec::new(), is_static);
        }
        if is_static {
            e.1.clear();
        }
        e.1.push(PoseSample { t_s, pose });
    }

    /// The frames from `frame` up to its root: `(frame, parent)` pairs.
    fn path_up(&self, frame: &str) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut cur = frame.to_string();
        while let Some((parent, _, _)) = self.edges.get(&cur) {
            if out.iter().any(|(c, _): &(String, String)| c == parent) || out.len() > 256 {
                break; // a cycle in garbage data
            }
            out.push((cur.clone(), parent.clone()));
            cur = parent.clone();
        }
        out
    }

    /// `parent_T_child` over time; `Err` says which frames are not connected.
    pub fn chain(&self, parent: &str, child: &str) -> Result<Vec<PoseSample>, String> {
        let up_c = self.path_up(child);
        let up_p = self.path_up(parent);
        let anc_c: Vec<&str> = std::iter::once(child)
            .chain(up_c.iter().map(|(_, p)| p.as_str()))
            .collect();
        let anc_p: Vec<&str> = std::iter::once(parent)
            .chain(up_p.iter().map(|(_, p)| p.as_str()))
            .collect();
        let Some((ic, ip)) = anc_c
            .iter()
            .enumerate()
            .find_map(|(i, a)| anc_p.iter().position(|b| b == a).map(|j| (i, j)))
        else {
            let known: Vec<&str> = self.edges.keys().map(String::as_str).collect();
            return Err(format!(
                "TF has no chain from {parent:?} to {child:?} (child frames seen: {})",
                if known.is_empty() {
                    "none".to_string()
                } else {
                    known.join(", ")
                }
            ));
        };
        // child -> ancestor edges and parent -> ancestor edges
        let edges_c: Vec<&(String, Vec<PoseSample>, bool)> =
            up_c[..ic].iter().filter_map(|(c, _)| self.edges.get(c)).collect();
        let edges_p: Vec<&(String, Vec<PoseSample>, bool)> =
            up_p[..ip].iter().filter_map(|(c, _)| self.edges.get(c)).collect();
        let all: Vec<_> = edges_c.iter().chain(&edges_p).collect();
        if all.is_empty() {
            return Err(format!("TF: {parent:?} and {child:?} are the same frame"));
        }
        let mut times: Vec<f64> = all
            .iter()
            .filter(|e| !e.2)
            .flat_map(|e| e.1.iter().map(|s| s.t_s))
            .collect();
        if times.is_empty() {
            times = all.iter().flat_map(|e| e.1.iter().map(|s| s.t_s)).collect();
        }
        times.sort_by(f64::total_cmp);
        times.dedup();
        let at = |e: &(String, Vec<PoseSample>, bool), t: f64| -> Option<Isometry3<f64>> {
            if e.2 {
                return e.1.last().map(|s| s.pose);
            }
            let i = e.1.partition_point(|s| s.t_s <= t);
            i.checked_sub(1).map(|k| e.1[k].pose)
        };
        let mut out = Vec::with_capacity(times.len());
        'time: for t in times {
            // anc_T_child = e(up to anc) ... composed from the ancestor down
            let mut anc_t_child = Isometry3::identity();
            for e in edges_c.iter().rev() {
                let Some(p) = at(e, t) else { continue 'time };
                anc_t_child *= p;
            }
            let mut anc_t_parent = Isometry3::identity();
            for e in edges_p.iter().rev() {
                let Some(p) = at(e, t) else { continue 'time };
                anc_t_parent *= p;
            }
            out.push(PoseSample {
                t_s: t,
                pose: anc_t_parent.inverse() * anc_t_child,
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn iso(x: f64, yaw_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
        )
    }

    /// base -> arm (static) -> flange (moving), looked up base -> flange and arm -> flange, and
    /// between two siblings; held values between samples.
    #[test]
    fn chains_compose_and_hold() {
        let mut tf = TfBuffer::default();
        tf.add("base", "arm", 0.0, iso(100.0, 90.0), true);
        tf.add("arm", "flange", 1.0, iso(10.0, 0.0), false);
        tf.add("arm", "flange", 2.0, iso(20.0, 0.0), false);
        tf.add("base", "camera", 0.5, iso(-5.0, 0.0), false);
        let c = tf.chain("base", "flange").unwrap();
        assert_eq!(c.len(), 2);
        let p = c[1].pose * nalgebra::Point3::origin();
        // arm turned 90 deg about z: its x runs along base y
        assert!(
            (p - nalgebra::Point3::new(100.0, 20.0, 0.0)).norm() < 1e-12,
            "{p}"
        );
        let s = tf.chain("camera", "flange").unwrap();
        let want = iso(-5.0, 0.0).inverse() * iso(100.0, 90.0) * iso(20.0, 0.0);
        assert!(
            (s.last().unwrap().pose.to_homogeneous() - want.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        assert!(tf.chain("base", "nowhere").unwrap_err().contains("no chain"));
    }
}
