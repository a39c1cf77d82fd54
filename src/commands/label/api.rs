//! The JSON the page and the server exchange.
//!
//! `GET /api/state`: every frame (`id`, `stage`, `image`, `rel`, `plane`, `url`, `label`,
//! `proposal`, `refused`), `order` (frame ids, worth a look first), `geometry` (per plane the
//! echo-to-axis shift `axis_offset_px` and the fan apex `apex_px`, as the detector uses them),
//! the labels `files` and `history` (changes undo can take back).
//!
//! `POST /api/label` takes one [`Change`]; it and `POST /api/undo` answer the frame changed,
//! its `label`, the new `order` and `history`. Labels: `null` (no row), `{"kind": "none"}`
//! (no needle), `{"kind": "point", "u": .., "v": ..}` (pixels).

use serde::Deserialize;
use serde_json::{json, Value};
use truscal_geometry::Plane;
use truscal_pipeline::label::{LabelError, LabelState, LabelStore};

/// A change the page asks for.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Change {
    /// The needle-axis point at `(u, v)`, pixels.
    Point {
        /// Frame id.
        frame: usize,
        /// Column, px.
        u: f64,
        /// Row, px.
        v: f64,
    },
    /// The detector's proposal taken as the label (its point, or "no needle" when it found
    /// nothing).
    Proposal {
        /// Frame id.
        frame: usize,
    },
    /// No needle in the frame.
    NoNeedle {
        /// Frame id.
        frame: usize,
    },
    /// The frame's row removed (not labelled).
    Clear {
        /// Frame id.
        frame: usize,
    },
}

fn label_json(l: LabelState) -> Value {
    match l {
        LabelState::Absent => Value::Null,
        LabelState::NoNeedle => json!({"kind": "none"}),
        LabelState::Point { u_px, v_px } => json!({"kind": "point", "u": u_px, "v": v_px}),
    }
}

/// A frame's URL: `/frames/` and its path relative to the folder, each part %-escaped.
fn frame_url(rel: &str) -> String {
    let mut out = String::from("/frames/");
    for (i, part) in rel.split('/').enumerate() {
        if i > 0 {
            out.push('/');
        }
        for b in part.bytes() {
            if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
                out.push(b as char);
            } else {
                out.push_str(&format!("%{b:02X}"));
            }
        }
    }
    out
}

/// The whole state of the store, for the page.
pub fn state(store: &LabelStore) -> Value {
    let frames: Vec<Value> = store
        .frames()
        .iter()
        .enumerate()
        .map(|(i, f)| {
            json!({
                "id": i,
                "stage": f.stage,
                "image": f.image,
                "rel": f.rel,
                "plane": f.plane.as_str(),
                "url": frame_url(&f.rel),
                "label": label_json(store.label(i)),
                "proposal": f.proposal.map(|p| json!({"uv": p.uv.map(|(u, v)| [u, v]), "score": p.score})),
                "refused": f.refused,
            })
        })
        .collect();
    let opts = store.detect_options();
    let geometry = |plane: Plane| match plane {
        Plane::S => json!({"axis_offset_px": opts.s.axis_offset_px, "apex_px": null}),
        Plane::T => {
            json!({"axis_offset_px": opts.t.axis_offset_px, "apex_px": opts.t.apex_px.map(|(u, v)| [u, v])})
        }
    };
    json!({
        "frames": frames,
        "order": store.look_order(),
        "geometry": {"S": geometry(Plane::S), "T": geometry(Plane::T)},
        "files": store.files().iter().map(|f| f.name.clone()).collect::<Vec<_>>(),
        "history": store.history_len(),
    })
}

/// The answer to a change of frame `frame`.
pub fn change(store: &LabelStore, frame: usize) -> Value {
    json!({
        "frame": frame,
        "label": label_json(store.label(frame)),
        "order": store.look_order(),
        "history": store.history_len(),
        "file": store.frames().get(frame).map(|f| store.files()[f.file].name.clone()),
    })
}

/// The answer when nothing changed (nothing to undo).
pub fn nothing(store: &LabelStore) -> Value {
    json!({"frame": null, "order": store.look_order(), "history": store.history_len()})
}

/// Applies `c` (saving the frame's labels file); the answer, `None` when there was no
/// such frame's proposal to take.
pub fn apply(store: &mut LabelStore, c: &Change) -> Result<Option<Value>, LabelError> {
    let (frame, state) = match *c {
        Change::Point { frame, u, v } => (frame, LabelState::Point { u_px: u, v_px: v }),
        Change::NoNeedle { frame } => (frame, LabelState::NoNeedle),
        Change::Clear { frame } => (frame, LabelState::Absent),
        Change::Proposal { frame } => {
            let count = store.frames().len();
            let f = store
                .frames()
                .get(frame)
                .ok_or(LabelError::UnknownFrame { frame, count })?;
            match f.proposal {
                Some(p) => (frame, LabelState::of_row(p.uv)),
                None => return Ok(None),
            }
        }
    };
    store.set(frame, state)?;
    Ok(Some(change(store, frame)))
}
