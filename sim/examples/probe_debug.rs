use nalgebra::Vector3;
use truscal_sim::*;
fn main() {
    let p = LinearPlane::default();
    let mut o = RenderOptions::default();
    o.tissue_gain_db = f64::NEG_INFINITY;
    let n = PlaneNeedle::from_pixel([400.0, 300.0], 0.0, Vector3::x(), p.spacing_mm, 1.27);
    let mut spec = FrameSpec::with_needle(Some(n));
    spec.tissue = TissueMap::uniform(0.0);
    let f = render_s_frame(&p, &o, &spec, 1);
    for v in 285..300 {
        println!(
            "{v} {:?}",
            (300..420)
                .step_by(20)
                .map(|u| f.image.get_pixel(u, v).0[0])
                .collect::<Vec<_>>()
        );
    }
}
