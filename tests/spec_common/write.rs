//! Writing a [`SpecSession`] as a session folder, and detections as a `tracks.csv`.

use std::fmt::Write as _;
use std::path::Path;

use super::{Plane, Pose, Rng, SpecSession, State, S_SIZE, T_SIZE};

fn pose_cells(p: &Pose) -> String {
    format!(
        "{:.6},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9}",
        p.t[0], p.t[1], p.t[2], p.q[0], p.q[1], p.q[2], p.q[3]
    )
}

/// The image file name of a state's frame.
pub fn image_name(s: &State) -> Option<String> {
    s.image.map(|(p, _)| format!("{}/{:04}.png", p.name(), s.frame))
}

impl SpecSession {
    /// Writes the session folder: `session.toml`, per stage `poses.csv` (recorded poses and
    /// motors) and `labels.csv` (true pixels; empty outside the image), `truth.json`.
    pub fn write(&self, root: &Path) {
        std::fs::create_dir_all(root).expect("mkdir");
        std::fs::write(
            root.join("session.toml"),
            "format = \"session/1\"\n\n[planes.S]\nspacing_mm = [0.1, 0.1]\n\n[planes.T]\nspacing_mm = [0.12, 0.12]\n",
        )
        .expect("session.toml");
        std::fs::write(root.join("truth.json"), self.truth.json()).expect("truth.json");
        for stage in &self.stages {
            let dir = root.join(&stage.name);
            std::fs::create_dir_all(&dir).expect("mkdir");
            let mut poses = String::from(
                "frame,needle_mm,probe_mm,probe_deg,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,s_image,t_image\n",
            );
            let mut labels = String::from("image,plane,u,v\n");
            for s in &stage.states {
                let (si, ti) = match s.image {
                    Some((Plane::S, _)) => (image_name(s).unwrap_or_default(), String::new()),
                    Some((Plane::T, _)) => (String::new(), image_name(s).unwrap_or_default()),
                    None => (String::new(), String::new()),
                };
                let _ = writeln!(
                    poses,
                    "{},{:.4},{:.4},{:.4},{},{},{si},{ti}",
                    s.frame,
                    s.recorded.d_n,
                    s.recorded.d_p,
                    s.recorded.theta_deg,
                    pose_cells(&s.right_rec),
                    pose_cells(&s.left_rec)
                );
                if let (Some((p, (u, v))), Some(name)) = (s.image, image_name(s)) {
                    let size = if p == Plane::S { S_SIZE } else { T_SIZE };
                    if (0.0..size.0).contains(&u) && (0.0..size.1).contains(&v) {
                        let _ = writeln!(labels, "{name},{},{u:.4},{v:.4}", p.name());
                    } else {
                        let _ = writeln!(labels, "{name},{},,", p.name());
                    }
                }
            }
            std::fs::write(dir.join("poses.csv"), poses).expect("poses.csv");
            if stage.states.iter().any(|s| s.image.is_some()) {
                std::fs::write(dir.join("labels.csv"), labels).expect("labels.csv");
            }
        }
    }

    /// A `tracks.csv` of detections: the true pixels plus N(0, `sigma_px`) per axis, with a
    /// score (so that the calibration treats them as a detector's); `keep(stage, state)` says
    /// which frames a detection was found in, `bias(stage, state)` adds a pixel offset.
    pub fn tracks_csv(
        &self,
        seed: u64,
        sigma_px: f64,
        keep: &dyn Fn(&str, &State) -> bool,
        bias: &dyn Fn(&str, &State) -> (f64, f64),
    ) -> String {
        let mut rng = Rng::new(seed ^ 0x5EED);
        let mut out = String::from("stage,frame,plane,image,u,v,score\n");
        for stage in &self.stages {
            for s in &stage.states {
                let (Some((p, (u, v))), Some(name)) = (s.image, image_name(s)) else {
                    continue;
                };
                let size = if p == Plane::S { S_SIZE } else { T_SIZE };
                let inside = (0.0..size.0).contains(&u) && (0.0..size.1).contains(&v);
                let (du, dv) = bias(&stage.name, s);
                if inside && keep(&stage.name, s) {
                    let _ = writeln!(
                        out,
                        "{},{},{},{name},{:.4},{:.4},0.9",
                        stage.name,
                        s.frame,
                        p.name(),
                        u + du + rng.normal(sigma_px),
                        v + dv + rng.normal(sigma_px)
                    );
                } else {
                    let _ = writeln!(out, "{},{},{},{name},,,0.01", stage.name, s.frame, p.name());
                }
            }
        }
        out
    }
}
