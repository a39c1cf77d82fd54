//! Tests of [`super`], kept apart to keep `session.rs` short.

use super::*;
use nalgebra::Point3;
use proptest::prelude::*;

const TOML: &str = "format = \"session/1\"\n\n[planes.S]\nspacing_mm = [0.10, 0.10]\n\n[planes.T]\n\
spacing_mm = [0.12, 0.125]\napex_px = [320.0, -80.0]\nroi_px = [10, 20, 640, 480]\n\n[needle]\ndiameter_mm = 1.27\n";

/// A session with pivot (columns shuffled), probe-init (images, labels), validation/combined.
fn write_session(root: &Path) {
    fs::write(root.join("session.toml"), TOML).expect("toml");
    let pivot = root.join("pivot");
    fs::create_dir_all(&pivot).expect("mkdir");
    fs::write(
        pivot.join("poses.csv"),
        "right_qw,right_qx,right_qy,right_qz,frame,right_x,right_y,right_z\n\
             1,0,0,0,0,10,20,30\n\
             0.7071067811865476,0,0,0.7071067811865476,1,11,21,31\n",
    )
    .expect("pivot");
    let init = root.join("probe-init");
    fs::create_dir_all(&init).expect("mkdir");
    fs::write(
            init.join("poses.csv"),
            "frame,time_s,needle_mm,probe_mm,probe_deg,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,\
left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,s_image,t_image\n\
3,0.5,,1.5,-2,1,2,3,0,0,0,1,4,5,6,0.7071067811865476,0,0,0.7071067811865476,S/0003.png,T/0003.png\n\
7,1.0,,,,1,2,3,0,0,0,1,,,,,,,,./S/0007.png,\n",
        )
        .expect("init");
    fs::write(
        init.join("labels.csv"),
        "image,plane,u,v\nS/0003.png,S,312.4,201.7\nT/0003.png,T,,\n",
    )
    .expect("labels");
    let val = root.join("validation/combined");
    fs::create_dir_all(&val).expect("mkdir");
    fs::write(
        val.join("poses.csv"),
        "frame,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,\
left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,t_image,extra_col\n\
0,0,0,0,0,0,0,1,0,0,0,0,0,0,1,T/0.png,x\n",
    )
    .expect("validation");
}

fn session() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().expect("tempdir");
    write_session(tmp.path());
    tmp
}

/// Loads a session after replacing file `rel` with `content`; returns the error message.
fn error_with(rel: &str, content: &str) -> String {
    let tmp = session();
    let p = tmp.path().join(rel);
    fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
    fs::write(&p, content).expect("write");
    match load_session(tmp.path()) {
        Ok(_) => panic!("{rel} with {content:?} loaded without error"),
        Err(e) => e.to_string(),
    }
}

fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "{msg:?} does not contain {p:?}");
    }
}

#[test]
fn well_formed_session_loads_with_the_right_values() {
    let tmp = session();
    let s = load_session(tmp.path()).expect("loads");
    let sp = s.config.spacing(Plane::S).expect("S spacing");
    assert_eq!((sp.sx_mm, sp.sy_mm), (0.10, 0.10));
    let t = s.config.plane(Plane::T);
    assert_eq!(t.spacing.map(|p| (p.sx_mm, p.sy_mm)), Some((0.12, 0.125)));
    assert_eq!(t.apex_px, Some([320.0, -80.0]));
    assert_eq!(
        t.roi_px,
        Some(RoiPx {
            x0: 10,
            y0: 20,
            width: 640,
            height: 480
        })
    );
    assert_eq!(s.config.needle.diameter_mm, Some(1.27));

    let names: Vec<&str> = s.stages.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["pivot", "probe-init", "validation/combined"]);
    let pivot = s.stage("pivot").expect("pivot");
    assert_eq!(pivot.kind, StageKind::Pivot);
    assert_eq!(pivot.rows.len(), 2);
    assert_eq!((pivot.rows[0].line, pivot.rows[1].line), (2, 3));
    let r = pivot.rows[1].right.expect("right pose").0;
    // qz = qw = sqrt(1/2): 90 degrees about z, so x maps to y; then the translation.
    let p = r * Point3::new(1.0, 0.0, 0.0);
    assert!((p - Point3::new(11.0, 22.0, 31.0)).norm() < 1e-12, "{p}");
    assert!(pivot.rows[0].left.is_none());

    let init = s.stage("probe-init").expect("probe-init");
    let r3 = init.row(3).expect("frame 3");
    assert_eq!(r3.time_s, Some(0.5));
    assert_eq!(
        r3.motors,
        Motors {
            needle_mm: None,
            probe_mm: Some(1.5),
            probe_deg: Some(-2.0)
        }
    );
    assert_eq!(r3.motors.state().needle_mm, 0.0);
    let l = r3.left.expect("left").0;
    // qx = qw = sqrt(1/2): 90 degrees about x, so y maps to z.
    let p = l * Point3::new(0.0, 1.0, 0.0);
    assert!((p - Point3::new(4.0, 5.0, 7.0)).norm() < 1e-12, "{p}");
    assert_eq!(r3.image(Plane::S), Some(Path::new("S/0003.png")));
    assert_eq!(
        init.image_path(Path::new("T/0003.png")),
        tmp.path().join("probe-init/T/0003.png")
    );
    let r7 = init.row(7).expect("frame 7");
    assert_eq!(
        r7.s_image.as_deref(),
        Some(Path::new("S/0007.png")),
        "./ is normalised"
    );
    assert_eq!(
        (r7.t_image.clone(), r7.left, r7.motors),
        (None, None, Motors::default())
    );
    let labels = init.labels.as_ref().expect("labels");
    assert_eq!(
        labels.get(Path::new("S/0003.png"), Plane::S).and_then(|l| l.uv),
        Some((312.4, 201.7))
    );
    let t_label = labels.get(Path::new("T/0003.png"), Plane::T).expect("T label");
    assert_eq!((t_label.uv, t_label.line), (None, 3));

    let v = s.stage("validation/combined").expect("validation");
    assert_eq!((v.kind, v.rows.len()), (StageKind::Validation, 1));
    let w: Vec<String> = s.warnings.iter().map(|w| w.to_string()).collect();
    for missing in ["needle-translation", "probe-translation", "probe-rotation"] {
        let text = format!("stage {missing} missing: skipped");
        assert!(w.iter().any(|m| m.contains(&text)), "{w:?}");
    }
    assert!(
        w.iter()
            .any(|m| m.contains("combined/poses.csv:1: unknown column extra_col")),
        "{w:?}"
    );
    assert_eq!(w.len(), 4, "{w:?}");
}

#[test]
fn unknown_keys_and_folders_are_warnings_naming_them() {
    let tmp = session();
    let text = format!("{TOML}colour = \"red\"\n[planes.S.more]\nx = 1\n[planes.X]\n");
    fs::write(tmp.path().join("session.toml"), text).expect("write");
    fs::create_dir_all(tmp.path().join("needle_translation")).expect("mkdir");
    let s = load_session(tmp.path()).expect("loads");
    let w: Vec<String> = s.warnings.iter().map(|w| w.to_string()).collect();
    for want in [
        "session.toml:13: unknown key `colour` in [needle] ignored (not part of session/1)",
        "session.toml:14: unknown key `more` in [planes.S] ignored (not part of session/1)",
        "session.toml:16: unknown key `X` in [planes] ignored (not part of session/1)",
    ] {
        assert!(w.iter().any(|m| m.ends_with(want)), "no {want:?} in {w:?}");
    }
    assert!(
        w.iter().any(|m| m.contains("unknown folder needle_translation")),
        "{w:?}"
    );
    // Known keys are still read.
    assert!(s.config.spacing(Plane::S).is_some());
}

#[test]
fn session_toml_errors_name_file_line_and_key() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let e = load_session(tmp.path()).expect_err("no session.toml").to_string();
    assert_eq!(
        e,
        format!(
            "{}: no session.toml in this folder: not a session (see docs/format.md)",
            tmp.path().display()
        )
    );

    let e = error_with(
        "session.toml",
        "format = \"session/1\"\n[planes.S\nspacing_mm = [1, 1]\n",
    );
    assert_has(&e, &["session.toml:2: TOML syntax error"]);
    let e = error_with("session.toml", "format = \"session/2\"\n");
    assert_has(
        &e,
        &["session.toml:1: key format: unsupported format version \"session/2\""],
    );
    let e = error_with("session.toml", "[needle]\ndiameter_mm = 1.0\n");
    assert_has(&e, &["session.toml: key format: missing"]);
    let e = error_with("session.toml", "format = 1\n");
    assert_has(&e, &["session.toml:1: key format: expected a string"]);
    for bad in ["[0.0, 0.1]", "[0.1, -0.1]", "[nan, 0.1]", "[inf, 0.1]"] {
        let e = error_with(
            "session.toml",
            &format!("format = \"session/1\"\n\n[planes.S]\nspacing_mm = {bad}\n"),
        );
        assert_has(
            &e,
            &[
                "session.toml:4: key planes.S.spacing_mm: pixel spacing",
                "must be finite and > 0",
            ],
        );
    }
    let e = error_with(
        "session.toml",
        "format = \"session/1\"\n[planes.T]\nspacing_mm = \"0.1\"\n",
    );
    assert_has(
        &e,
        &[
            "session.toml:3: key planes.T.spacing_mm: expected an array of 2 numbers",
            "string",
        ],
    );
    let e = error_with(
        "session.toml",
        "format = \"session/1\"\n[planes.T]\nspacing_mm = [0.1]\n",
    );
    assert_has(
        &e,
        &["session.toml:3: key planes.T.spacing_mm", "an array of 1 values"],
    );
    let e = error_with(
        "session.toml",
        "format = \"session/1\"\n[planes.T]\nroi_px = [0, 0, 0.5, 10]\n",
    );
    assert_has(&e, &["session.toml:3: key planes.T.roi_px"]);
    let e = error_with("session.toml", "format = \"session/1\"\nplanes = 3\n");
    assert_has(
        &e,
        &["session.toml:2: key planes: expected a table, found integer"],
    );
    let e = error_with(
        "session.toml",
        "format = \"session/1\"\n[needle]\ndiameter_mm = -1\n",
    );
    assert_has(&e, &["session.toml:3: key needle.diameter_mm"]);
}

const PIVOT_HEADER: &str = "frame,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw\n";

#[test]
fn poses_csv_errors_name_file_line_and_column() {
    let e = error_with(
        "pivot/poses.csv",
        "frame,right_x,right_y,right_z,right_qx,right_qy,right_qz\n1,0,0,0,0,0,0\n",
    );
    assert_has(
        &e,
        &["pivot/poses.csv:1: missing column right_qw (required by a pivot stage)"],
    );
    let e = error_with("needle-translation/poses.csv", PIVOT_HEADER);
    assert_has(&e, &["needle-translation/poses.csv:1: missing column needle_mm"]);
    let e = error_with("probe-init/poses.csv", &format!("{}\n", PIVOT_HEADER.trim_end()));
    assert_has(&e, &["probe-init/poses.csv:1: missing column left_x"]);

    for (v, what) in [
        ("NaN", "a finite number"),
        ("inf", "a finite number"),
        ("abc", "a number"),
    ] {
        let e = error_with(
            "pivot/poses.csv",
            &format!("{PIVOT_HEADER}0,0,0,0,0,0,0,1\n1,{v},0,0,0,0,0,1\n"),
        );
        assert_has(
            &e,
            &[&format!(
                "pivot/poses.csv:3: column right_x: \"{v}\" is not {what}"
            )],
        );
    }
    let e = error_with("pivot/poses.csv", &format!("{PIVOT_HEADER}0,0,0,0,0,0,0,abc\n"));
    assert_has(
        &e,
        &["pivot/poses.csv:2: column right_qw: \"abc\" is not a number"],
    );
    let e = error_with("pivot/poses.csv", &format!("{PIVOT_HEADER}1.5,0,0,0,0,0,0,1\n"));
    assert_has(
        &e,
        &["pivot/poses.csv:2: column frame: \"1.5\" is not an integer"],
    );
    let e = error_with("pivot/poses.csv", &format!("{PIVOT_HEADER},0,0,0,0,0,0,1\n"));
    assert_has(&e, &["pivot/poses.csv:2: column frame: empty"]);

    let e = error_with("pivot/poses.csv", &format!("{PIVOT_HEADER}0,1,2,3,0,0,0,0\n"));
    assert_has(
        &e,
        &["pivot/poses.csv:2: columns right_qx..right_qw:", "not a rotation"],
    );
    let e = error_with(
        "pivot/poses.csv",
        &format!("{PIVOT_HEADER}0,1,2,3,0,0,0,1\n\n1,1,2,3,0,0,0,1\n0,1,2,3,0,0,0,1\n"),
    );
    assert_has(&e, &["pivot/poses.csv:5: frame 0 already used on line 2"]);
    let e = error_with("pivot/poses.csv", &format!("{PIVOT_HEADER}0,1,2,3,0,0,,\n"));
    assert_has(
        &e,
        &["pivot/poses.csv:2: pose right is partly filled (empty: right_qz, right_qw)"],
    );
    let e = error_with("pivot/poses.csv", &format!("{PIVOT_HEADER}0,1,2,3,0,0,0\n"));
    assert_has(&e, &["pivot/poses.csv:2: row has 7 fields, the header has 8"]);
    let e = error_with("pivot/poses.csv", "");
    assert_has(&e, &["pivot/poses.csv:1: no header row"]);
    let e = error_with("pivot/poses.csv", "frame,frame\n");
    assert_has(&e, &["pivot/poses.csv:1: column frame appears twice"]);

    let init = "frame,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,\
left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,s_image\n";
    for (path, why) in [
        ("../x.png", "leaves the stage folder"),
        ("S/../../x.png", "leaves"),
        ("/etc/x.png", "is absolute"),
        ("C:\\x.png", "is absolute"),
    ] {
        let rows =
            format!("{init}1,0,0,0,0,0,0,1,0,0,0,0,0,0,1,S/1.png\n2,0,0,0,0,0,0,1,0,0,0,0,0,0,1,{path}\n");
        let e = error_with("probe-init/poses.csv", &rows);
        assert_has(
            &e,
            &[&format!(
                "probe-init/poses.csv:3: column s_image: image path {path:?} {why}"
            )],
        );
    }
}

#[test]
fn labels_errors_name_file_and_line() {
    let e = error_with(
        "probe-init/labels.csv",
        "image,plane,u,v\nS/1.png,S,1,2\nS/2.png,X,1,2\n",
    );
    assert_has(
        &e,
        &["probe-init/labels.csv:3: column plane: \"X\" is not a plane"],
    );
    let e = error_with("probe-init/labels.csv", "image,plane,u,v\nS/1.png,S,1,\n");
    assert_has(&e, &["probe-init/labels.csv:2: column v: empty while u is set"]);
    let e = error_with(
        "probe-init/labels.csv",
        "image,plane,u,v\nS/1.png,S,1,2\n./S/1.png,S,3,4\n",
    );
    assert_has(
        &e,
        &["probe-init/labels.csv:3: image S/1.png plane S already labelled on line 2"],
    );
    let e = error_with("probe-init/labels.csv", "image,plane,u,v\n../S/1.png,S,1,2\n");
    assert_has(
        &e,
        &["probe-init/labels.csv:2: column image: image path \"../S/1.png\""],
    );
    let e = error_with("probe-init/labels.csv", "image,plane,u\nS/1.png,S,1\n");
    assert_has(&e, &["probe-init/labels.csv:1: missing column v"]);
}

#[test]
fn stage_folder_without_poses_is_skipped_with_a_warning() {
    let tmp = session();
    fs::create_dir_all(tmp.path().join("probe-rotation/T")).expect("mkdir");
    let s = load_session(tmp.path()).expect("loads");
    assert!(s.stage("probe-rotation").is_none());
    assert!(s.warnings.iter().any(|w| w
        .to_string()
        .contains("probe-rotation/poses.csv: stage probe-rotation has no poses.csv")));
}

#[test]
fn relative_paths_are_normalised_or_refused() {
    assert_eq!(relative_path("./S//1.png"), Ok(PathBuf::from("S/1.png")));
    assert_eq!(relative_path("S\\1.png"), Ok(PathBuf::from("S/1.png")));
    assert!(relative_path(".").is_err());
    assert!(relative_path("a/../b").is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn random_poses_csv_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        for kind in [StageKind::Pivot, StageKind::ProbeInit] {
            let _ = parse_poses(&bytes, Path::new("poses.csv"), kind);
        }
    }

    #[test]
    fn csv_like_poses_never_panic(
        body in "(frame|right_[xyzqw]{1,2}|left_q[xyzw]|s_image|,|\n|-?[0-9]{1,3}(\\.[0-9])?|nan|inf|\\.\\./a|\"|/x){0,60}"
    ) {
        let text = format!("{}{body}", PIVOT_HEADER);
        let _ = parse_poses(text.as_bytes(), Path::new("poses.csv"), StageKind::Pivot);
        let _ = parse_poses(body.as_bytes(), Path::new("poses.csv"), StageKind::Validation);
    }

    #[test]
    fn random_session_toml_never_panics(text in "\\PC{0,200}") {
        let _ = SessionConfig::parse(&text, Path::new("session.toml"));
    }

    #[test]
    fn toml_like_session_never_panics(
        body in "(format|=|\"session/1\"|\\[planes\\.[ST]\\]|\\[needle\\]|spacing_mm|roi_px|apex_px|diameter_mm|\\[|\\]|,|-?[0-9]{1,3}(\\.[0-9]+)?|nan|inf|0x1F|\n| ){0,40}"
    ) {
        let _ = SessionConfig::parse(&body, Path::new("session.toml"));
    }
}

/// A key close to a known key of its table is a likely typo: an error naming the file, the
/// line, the table and the key meant, unless allowed (then the warning says it). A misspelt
/// root key is reported as such, not as a missing `format`.
#[test]
fn likely_typos_of_keys_are_errors_unless_allowed() {
    let cases = [
        (
            TOML.replacen("spacing_mm", "spacng_mm", 1),
            4,
            "unknown key `spacng_mm` in [planes.S]; did you mean `spacing_mm`?",
        ),
        (
            TOML.replacen("[needle]\ndiameter_mm", "[needle]\ndiameter", 1),
            12,
            "unknown key `diameter` in [needle]; did you mean `diameter_mm`?",
        ),
        (
            TOML.replacen("[planes.T]", "[planes.t]", 1),
            6,
            "unknown key `t` in [planes]; did you mean `T`?",
        ),
        (
            TOML.replacen("format =", "fromat =", 1),
            1,
            "unknown key `fromat` at the top level; did you mean `format`?",
        ),
    ];
    for (text, line, want) in cases {
        let tmp = session();
        let file = tmp.path().join("session.toml");
        fs::write(&file, &text).expect("write");
        let e = load_session(tmp.path()).expect_err(want).to_string();
        assert_eq!(e, format!("{}:{line}: {want}", file.display()));
        let read = ReadOptions {
            allow_unknown_keys: true,
        };
        let s = match load_session_with(tmp.path(), &read) {
            Ok(s) => s,
            // without `format` the file is still refused, for that reason
            Err(e) => {
                assert!(
                    want.contains("fromat") && e.to_string().contains("key format: missing"),
                    "{e}"
                );
                continue;
            }
        };
        let (head, meant) = want.split_once("; ").expect("two parts");
        let warned = format!("{}:{line}: {head} ignored ({meant})", file.display());
        assert!(
            s.warnings.iter().any(|w| w.to_string() == warned),
            "no {warned:?} in {:?}",
            s.warnings
        );
    }
}
