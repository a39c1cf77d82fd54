//! Reading frames: 8- or 16-bit grayscale PNG (16-bit scaled to 8-bit, colour converted to luma).
//!
//! [`load_frame_with`] decodes into buffers kept by the caller ([`FrameBuffers`], e.g. one per
//! worker thread): the file's bytes and the 8-bit gray pixels of the common case are reused from
//! frame to frame instead of allocated (and faulted in) anew. Other PNG kinds go through the
//! `image` crate.

use std::fs::File;
use std::io::{Cursor, Read};
use std::path::Path;

use image::{DynamicImage, GrayImage};

use crate::error::PipelineError;

/// Reusable buffers of [`load_frame_with`] (grown on demand).
#[derive(Debug, Default)]
pub struct FrameBuffers {
    bytes: Vec<u8>,
    pixels: Vec<u8>,
}

impl FrameBuffers {
    /// Gives a frame's pixel buffer back for the next [`load_frame_with`].
    pub fn recycle(&mut self, frame: GrayImage) {
        self.pixels = frame.into_raw();
    }
}

/// Reads a frame (see the module docs) with fresh buffers.
pub fn load_frame(path: &Path) -> Result<GrayImage, PipelineError> {
    load_frame_with(path, &mut FrameBuffers::default())
}

/// Reads a frame (see the module docs) with the buffers in `bufs`; errors name the file.
pub fn load_frame_with(path: &Path, bufs: &mut FrameBuffers) -> Result<GrayImage, PipelineError> {
    bufs.bytes.clear();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bufs.bytes))
        .map_err(|e| PipelineError::io(path, "read", e))?;
    let unreadable = |e: &dyn std::fmt::Display| PipelineError::Image {
        path: path.to_path_buf(),
        message: format!("not a readable image (truncated or not a PNG?): {e}"),
    };
    if let Some(gray) = decode_gray8_png(&bufs.bytes, &mut bufs.pixels).map_err(|e| unreadable(&e))? {
        return Ok(gray);
    }
    let img = image::load_from_memory(&bufs.bytes).map_err(|e| unreadable(&e))?;
    Ok(match img {
        DynamicImage::ImageLuma8(g) => g,
        DynamicImage::ImageLuma16(g) => GrayImage::from_fn(g.width(), g.height(), |x, y| {
            image::Luma([scale16(g.get_pixel(x, y)[0])])
        }),
        DynamicImage::ImageLumaA16(g) => GrayImage::from_fn(g.width(), g.height(), |x, y| {
            image::Luma([scale16(g.get_pixel(x, y)[0])])
        }),
        other => other.to_luma8(),
    })
}

/// The PNG file signature.
const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

/// Decodes an 8-bit grayscale PNG (1-, 2- and 4-bit gray expanded) into `pixels` (its buffer
/// is moved into the image); `Ok(None)` for other kinds, which the caller decodes otherwise.
fn decode_gray8_png(bytes: &[u8], pixels: &mut Vec<u8>) -> Result<Option<GrayImage>, png::DecodingError> {
    if !bytes.starts_with(&PNG_SIGNATURE) {
        return Ok(None);
    }
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder.read_info()?;
    if reader.output_color_type() != (png::ColorType::Grayscale, png::BitDepth::Eight) {
        return Ok(None);
    }
    let (w, h) = (reader.info().width, reader.info().height);
    let Some(size) = reader.output_buffer_size() else {
        return Ok(None);
    };
    let mut buf = std::mem::take(pixels);
    // (no clearing pass: the decoder writes every byte)
    buf.resize(size, 0);
    reader.next_frame(&mut buf)?;
    buf.truncate(w as usize * h as usize);
    Ok(GrayImage::from_raw(w, h, buf))
}

/// A 16-bit intensity scaled to 8 bits, rounded (65535 -> 255, 257 k -> k).
fn scale16(v: u16) -> u8 {
    ((u32::from(v) * 255 + 32767) / 65535) as u8
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    fn assert_has(msg: &str, parts: &[&str]) {
        for p in parts {
            assert!(msg.contains(p), "{msg:?} lacks {p:?}");
        }
    }

    #[test]
    fn load_frame_reads_8_and_16_bit_gray_and_rgb_and_names_bad_files() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let g8 = GrayImage::from_fn(5, 3, |x, y| image::Luma([(10 * x + 50 * y) as u8]));
        let p8 = tmp.path().join("g8.png");
        g8.save(&p8).expect("save");
        assert_eq!(load_frame(&p8).expect("8-bit"), g8);

        let g16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 2, |x, _| {
            image::Luma([[0u16, 257, 65535, 32896][x as usize]])
        });
        let p16 = tmp.path().join("g16.png");
        g16.save(&p16).expect("save");
        let back = load_frame(&p16).expect("16-bit");
        assert_eq!(back.as_raw()[..4], [0, 1, 255, 128]);

        let rgb = image::RgbImage::from_pixel(2, 2, image::Rgb([200, 200, 200]));
        let prgb = tmp.path().join("rgb.png");
        rgb.save(&prgb).expect("save");
        assert_eq!(load_frame(&prgb).expect("rgb").get_pixel(1, 1)[0], 200);

        let e = load_frame(&tmp.path().join("missing.png"))
            .expect_err("missing")
            .to_string();
        assert_has(&e, &["missing.png: cannot read"]);
        let bytes = fs::read(&p8).expect("read");
        let cut = tmp.path().join("cut.png");
        fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
        let e = load_frame(&cut).expect_err("truncated").to_string();
        assert_has(&e, &["cut.png: not a readable image"]);
        let text = tmp.path().join("text.png");
        fs::write(&text, "hello").expect("write");
        assert_has(
            &load_frame(&text).expect_err("text").to_string(),
            &["text.png: not a readable image"],
        );
    }

    #[test]
    fn reused_buffers_give_the_same_frames_whatever_came_before() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let big = GrayImage::from_fn(64, 48, |x, y| image::Luma([(x * 3 + y * 5) as u8]));
        let small = GrayImage::from_fn(7, 5, |x, y| image::Luma([(200 - x * 9 - y) as u8]));
        let g16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 2, |x, _| {
            image::Luma([[0u16, 257, 65535, 32896][x as usize]])
        });
        let (pb, ps, p16) = (
            tmp.path().join("b.png"),
            tmp.path().join("s.png"),
            tmp.path().join("w.png"),
        );
        big.save(&pb).expect("save");
        small.save(&ps).expect("save");
        g16.save(&p16).expect("save");
        let mut bufs = FrameBuffers::default();
        for p in [&pb, &ps, &p16, &ps, &pb] {
            let got = load_frame_with(p, &mut bufs).expect("decode");
            assert_eq!(got, load_frame(p).expect("decode"), "{}", p.display());
            bufs.recycle(got);
        }
        assert_eq!(load_frame_with(&ps, &mut bufs).expect("decode"), small);
    }
}
