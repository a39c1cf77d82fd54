use std::fs;
use std::path::Path;

use super::compare::{compare_passes, passes_csv};
use super::source::check_labels_name;
use super::*;
use crate::config::ReadOptions;

/// A 4x3 gray PNG at `path` (folders created).
fn png(path: &Path) {
    fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    image::GrayImage::from_pixel(4, 3, image::Luma([90]))
        .save(path)
        .expect("png");
}

/// A folder of images: S/a.png, S/b.png, T/c.png, with labels.csv labelling T/c.png and S/b.png.
fn folder() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().expect("tempdir");
    for f in ["S/a.png", "S/b.png", "T/c.png"] {
        png(&tmp.path().join(f));
    }
    fs::write(
        tmp.path().join("labels.csv"),
        "image,plane,u,v\nT/c.png,T,1.5,2.25\nS/b.png,S,,\n",
    )
    .expect("labels");
    tmp
}

fn open(dir: &Path) -> LabelStore {
    LabelStore::open(dir, &LabelOptions::default()).expect("open").0
}

fn point(u_px: f64, v_px: f64) -> LabelState {
    LabelState::Point { u_px, v_px }
}

fn rels(s: &LabelStore) -> Vec<&str> {
    s.frames().iter().map(|f| f.rel.as_str()).collect()
}

/// A folder's frames are its labels rows, then the other images by plane and name; the labels
/// come from the file.
#[test]
fn a_folder_lists_its_labelled_and_unlabelled_images() {
    let tmp = folder();
    let s = open(tmp.path());
    assert_eq!(s.input(), &LabelInput::Folder);
    assert_eq!(rels(&s), ["T/c.png", "S/b.png", "S/a.png"]);
    assert_eq!(s.label(0), point(1.5, 2.25));
    assert_eq!(s.label(1), LabelState::NoNeedle);
    assert_eq!(s.label(2), LabelState::Absent);
    assert_eq!(s.frames()[2].plane, Plane::S);
    assert!(s.frames().iter().all(|f| f.refused.is_none()));
}

/// Every change rewrites the file at once with a row per labelled frame; the first save keeps
/// the file as it was in labels.csv.bak, later saves leave that backup alone; undo takes
/// changes back in reverse order and saves too; a change to the same value saves nothing.
#[test]
fn changes_are_saved_at_once_with_a_backup_and_undone() {
    let tmp = folder();
    let file = tmp.path().join("labels.csv");
    let bak = tmp.path().join("labels.csv.bak");
    let original = fs::read_to_string(&file).expect("read");
    let mut s = open(tmp.path());
    assert_eq!(s.set(2, point(3.25, 1.0)).expect("set"), Some(file.clone()));
    let one = "image,plane,u,v\nT/c.png,T,1.5,2.25\nS/b.png,S,,\nS/a.png,S,3.25,1\n";
    assert_eq!(fs::read_to_string(&file).expect("read"), one);
    assert_eq!(fs::read_to_string(&bak).expect("backup"), original);
    s.set(0, LabelState::NoNeedle).expect("set");
    s.set(1, LabelState::Absent).expect("set");
    assert_eq!(
        fs::read_to_string(&file).expect("read"),
        "image,plane,u,v\nT/c.png,T,,\nS/a.png,S,3.25,1\n"
    );
    assert_eq!(
        fs::read_to_string(&bak).expect("backup"),
        original,
        "the backup is the file before the run"
    );
    assert_eq!(s.set(1, LabelState::Absent).expect("no change"), None);
    assert_eq!(s.history_len(), 3);
    assert_eq!(s.undo().expect("undo"), Some(1));
    assert_eq!(s.undo().expect("undo"), Some(0));
    assert_eq!(fs::read_to_string(&file).expect("read"), one);
    assert_eq!(s.undo().expect("undo"), Some(2));
    assert_eq!(s.undo().expect("nothing left"), None);
    assert_eq!(fs::read_to_string(&file).expect("read"), original);
    assert!(matches!(
        s.set(9, LabelState::NoNeedle),
        Err(LabelError::UnknownFrame { frame: 9, count: 3 })
    ));
    assert!(matches!(
        s.set(0, point(f64::NAN, 1.0)),
        Err(LabelError::BadPoint { .. })
    ));
    // a new store on the saved file reads back what was saved
    s.set(2, point(0.5, 0.75)).expect("set");
    let again = open(tmp.path());
    assert_eq!(
        (0..3).map(|i| again.label(i)).collect::<Vec<_>>(),
        (0..3).map(|i| s.label(i)).collect::<Vec<_>>()
    );
}

/// A file changed by someone else since it was read is not overwritten, and the label stays.
#[test]
fn a_file_changed_on_disk_is_not_overwritten() {
    let tmp = folder();
    let file = tmp.path().join("labels.csv");
    let mut s = open(tmp.path());
    fs::write(&file, "image,plane,u,v\nT/c.png,T,7,7\n").expect("write");
    let err = s.set(2, LabelState::NoNeedle).expect_err("changed on disk");
    assert!(matches!(err, LabelError::ChangedOnDisk { .. }), "{err}");
    assert!(err.to_string().contains("labels.csv: changed on disk"), "{err}");
    assert_eq!(s.label(2), LabelState::Absent);
    assert_eq!(s.history_len(), 0);
    assert_eq!(
        fs::read_to_string(&file).expect("read"),
        "image,plane,u,v\nT/c.png,T,7,7\n"
    );
}

/// A labels file with other columns would lose them when rewritten: refused, naming the column.
#[test]
fn a_labels_file_with_other_columns_is_refused() {
    let tmp = folder();
    fs::write(
        tmp.path().join("labels.csv"),
        "image,plane,u,v,note\nT/c.png,T,1,2,x\n",
    )
    .expect("write");
    let err = LabelStore::open(tmp.path(), &LabelOptions::default()).expect_err("extra column");
    let msg = err.to_string();
    assert!(
        msg.contains("labels.csv:1: unknown column note") || msg.contains("unknown column note"),
        "{msg}"
    );
    assert!(msg.contains("would drop it"), "{msg}");
}

#[test]
fn labels_file_names_are_plain_csv_names() {
    assert!(check_labels_name("labels-b.csv").is_ok());
    for bad in [
        "../x.csv",
        "a/b.csv",
        "x.txt",
        ".csv",
        ".hidden.csv",
        "poses.csv",
        "/abs.csv",
    ] {
        assert!(check_labels_name(bad).is_err(), "{bad}");
    }
}

/// A second observer's file starts empty on the same frames; labels.csv is left alone.
#[test]
fn a_second_pass_goes_to_its_own_file_on_the_same_frames() {
    let tmp = folder();
    let opts = LabelOptions {
        labels_file: "labels-b.csv".into(),
        ..LabelOptions::default()
    };
    let (mut s, _) = LabelStore::open(tmp.path(), &opts).expect("open");
    assert_eq!(rels(&s), ["T/c.png", "S/b.png", "S/a.png"]);
    assert!((0..3).all(|i| s.label(i) == LabelState::Absent));
    s.set(0, point(1.0, 2.0)).expect("set");
    s.set(1, point(2.0, 2.0)).expect("set");
    s.set(2, LabelState::NoNeedle).expect("set");
    assert!(
        !tmp.path().join("labels-b.csv.bak").exists(),
        "no file before: no backup"
    );
    assert_eq!(
        fs::read_to_string(tmp.path().join("labels.csv")).expect("read"),
        "image,plane,u,v\nT/c.png,T,1.5,2.25\nS/b.png,S,,\n"
    );
    let (planes, warnings) =
        compare_passes(tmp.path(), "labels-b.csv", &ReadOptions::default()).expect("compare");
    assert!(warnings.is_empty(), "{warnings:?}");
    let (sp, tp) = (&planes[0], &planes[1]);
    assert_eq!(
        (sp.plane, sp.both, sp.one_needle, sp.second_only),
        (Plane::S, 0, 1, 1)
    );
    assert_eq!((tp.plane, tp.both, tp.one_needle), (Plane::T, 1, 0));
    // T/c.png: (1.5, 2.25) against (1, 2)
    assert!(
        (tp.median_px - 0.5f64.hypot(0.25)).abs() < 1e-12,
        "{}",
        tp.median_px
    );
    assert_eq!(tp.mm_per_px, None, "no session.toml: no spacing");
    let csv = passes_csv(&planes);
    assert!(csv.starts_with("stage,image,plane,outcome,first_u"), "{csv}");
    assert!(csv.contains(",S/b.png,S,one-needle,,,2,2,,\n"), "{csv}");
    assert!(csv.contains(",S/a.png,S,second-only,,,,,,\n"), "{csv}");
    assert!(compare_passes(tmp.path(), "labels-c.csv", &ReadOptions::default()).is_err());
}

/// Only frames are served: files of the folder that are not frames, `..` and absolute paths
/// are refused.
#[test]
fn only_frames_inside_the_folder_are_served() {
    let tmp = folder();
    let s = open(tmp.path());
    let root = s.root().to_path_buf();
    assert_eq!(
        s.frame_file("S/a.png").expect("a frame"),
        (2, root.join("S/a.png"))
    );
    assert_eq!(s.frame_file("./S//a.png").expect("a frame").0, 2);
    assert!(matches!(
        s.frame_file("labels.csv"),
        Err(PathRefusal::NotAFrame { .. })
    ));
    assert!(matches!(
        s.frame_file("S/../labels.csv"),
        Err(PathRefusal::ParentDir { .. })
    ));
    assert!(matches!(
        s.frame_file("/etc/passwd"),
        Err(PathRefusal::Absolute { .. })
    ));
}

/// A labels row whose image is a link out of the folder keeps its row, but its image is
/// neither listed for showing nor labellable.
#[cfg(unix)]
#[test]
fn a_frame_linked_out_of_the_folder_is_refused_but_its_row_kept() {
    let outside = tempfile::tempdir().expect("tempdir");
    png(&outside.path().join("x.png"));
    let tmp = folder();
    std::os::unix::fs::symlink(outside.path().join("x.png"), tmp.path().join("S/x.png")).expect("symlink");
    fs::write(tmp.path().join("labels.csv"), "image,plane,u,v\nS/x.png,S,1,1\n").expect("labels");
    let (mut s, warnings) = LabelStore::open(tmp.path(), &LabelOptions::default()).expect("open");
    assert_eq!(rels(&s)[0], "S/x.png");
    assert!(s.frames()[0]
        .refused
        .as_deref()
        .unwrap_or("")
        .contains("outside the labelled folder"));
    assert!(
        warnings.iter().any(|w| w.message.contains("S/x.png")),
        "{warnings:?}"
    );
    assert!(matches!(
        s.frame_file("S/x.png"),
        Err(PathRefusal::Outside { .. })
    ));
    assert!(matches!(
        s.set(0, LabelState::NoNeedle),
        Err(LabelError::Refused { .. })
    ));
    s.set(1, LabelState::NoNeedle).expect("another frame");
    let text = fs::read_to_string(tmp.path().join("labels.csv")).expect("read");
    assert!(text.contains("S/x.png,S,1,1\n"), "{text}");
}

/// Frames worth a look: a label against its proposal first, then unlabelled frames by
/// score, then labels that agree.
#[test]
fn frames_worth_a_look_come_first() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for i in 0..6 {
        png(&tmp.path().join(format!("S/{i}.png")));
    }
    let mut s = open(tmp.path());
    let prop = |uv: Option<(f64, f64)>, score: f64| Some(Proposal { uv, score });
    s.frames[0].proposal = prop(Some((10.0, 10.0)), 0.9); // label 1 px off: agrees
    s.frames[1].proposal = prop(Some((10.0, 10.0)), 0.8); // unlabelled
    s.frames[2].proposal = prop(Some((10.0, 10.0)), 0.9); // label 8 px off
    s.frames[3].proposal = prop(None, 0.1); // unlabelled, lower score
    s.frames[4].proposal = prop(Some((10.0, 10.0)), 0.9); // marked no needle: disagrees on the needle
    s.frames[5].proposal = None; // unreadable to the detector: score 0
    s.set(0, point(11.0, 10.0)).expect("set");
    s.set(2, point(10.0, 18.0)).expect("set");
    s.set(4, LabelState::NoNeedle).expect("set");
    assert_eq!(s.disagreement_px(2), Some(8.0));
    assert_eq!(s.disagreement_px(4), Some(f64::INFINITY));
    assert_eq!(s.disagreement_px(1), None);
    assert_eq!(s.look_order(), [4, 2, 5, 3, 1, 0]);
}

/// The frames of a session's image stages, each with its own labels file; a stage folder
/// alone gives that stage's frames, named relative to it.
#[test]
fn a_session_and_a_stage_folder_list_their_stages_frames() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let root = tmp.path();
    fs::write(root.join("session.toml"), "format = \"session/1\"\n").expect("toml");
    let header = "frame,right_x,right_y,right_z,right_qx,right_qy,right_qz,right_qw,\
left_x,left_y,left_z,left_qx,left_qy,left_qz,left_qw,s_image,t_image\n";
    let dir = root.join("probe-init");
    fs::create_dir_all(&dir).expect("mkdir");
    let mut poses = header.to_string();
    for frame in [4, 5] {
        poses.push_str(&format!(
            "{frame},0,0,0,0,0,0,1,0,0,0,0,0,0,1,S/{frame}.png,T/{frame}.png\n"
        ));
        png(&dir.join(format!("S/{frame}.png")));
        png(&dir.join(format!("T/{frame}.png")));
    }
    fs::write(dir.join("poses.csv"), poses).expect("poses");
    fs::write(dir.join("labels.csv"), "image,plane,u,v\nT/5.png,T,1,2\n").expect("labels");
    let (mut s, _) = LabelStore::open(root, &LabelOptions::default()).expect("session");
    assert_eq!(s.input(), &LabelInput::Session);
    assert_eq!(
        rels(&s),
        [
            "probe-init/S/4.png",
            "probe-init/T/4.png",
            "probe-init/S/5.png",
            "probe-init/T/5.png"
        ]
    );
    assert_eq!(s.frames()[3].frame_id, Some(5));
    assert_eq!(s.label(3), point(1.0, 2.0));
    assert_eq!(s.files()[0].name, "probe-init/labels.csv");
    s.set(0, LabelState::NoNeedle).expect("set");
    assert_eq!(
        fs::read_to_string(dir.join("labels.csv")).expect("read"),
        "image,plane,u,v\nS/4.png,S,,\nT/5.png,T,1,2\n"
    );
    let (st, _) = LabelStore::open(&dir, &LabelOptions::default()).expect("stage");
    assert!(matches!(st.input(), LabelInput::Stage { stage, .. } if stage == "probe-init"));
    assert_eq!(rels(&st), ["S/4.png", "T/4.png", "S/5.png", "T/5.png"]);
    assert!(matches!(
        st.frame_file("../session.toml"),
        Err(PathRefusal::ParentDir { .. })
    ));
    let err = LabelStore::open(&root.join("nope"), &LabelOptions::default()).expect_err("missing");
    assert!(err.to_string().ends_with("nope: no such folder"), "{err}");
    let empty = tempfile::tempdir().expect("tempdir");
    let err = LabelStore::open(empty.path(), &LabelOptions::default()).expect_err("no frames");
    assert!(err.to_string().contains("no frames to label"), "{err}");
}
