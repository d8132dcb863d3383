//! Camera frames: raw `sensor_msgs/Image` pixels encoded as PNG (lossless, so every pixel
//! survives), `sensor_msgs/CompressedImage` passed through as sent (PNG or JPEG, recognised by
//! their bytes, not only by the `format` string).

use std::io::Cursor;

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

use super::read::Frame;
use crate::episode::{CameraSpec, ImageFormat};

/// The file the dataset stores for a frame.
pub(super) fn encode(frame: &Frame) -> Result<Vec<u8>, String> {
    match frame {
        Frame::Pending(_) => Err("a frame not decoded yet".into()),
        Frame::Compressed { data, .. } => {
            sniff(data)?;
            Ok(data.clone())
        }
        Frame::Raw {
            width,
            height,
            encoding,
            step,
            data,
        } => {
            let rgb = to_rgb(*width, *height, encoding, *step, data)?;
            let mut out = Vec::with_capacity(rgb.len() / 2);
            PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Sub)
                .write_image(&rgb, *width, *height, ExtendedColorType::Rgb8)
                .map_err(|e| format!("PNG encoding failed: {e}"))?;
            Ok(out)
        }
    }
}

/// The camera spec a frame gives (`encoded` is what [`encode`] made of it).
pub(super) fn frame_spec(name: &str, frame: &Frame, encoded: &[u8]) -> Result<CameraSpec, String> {
    match frame {
        Frame::Raw { width, height, .. } => Ok(CameraSpec {
            name: name.into(),
            width: *width,
            height: *height,
            format: ImageFormat::Png,
        }),
        Frame::Pending(_) => Err("a frame not decoded yet".into()),
        Frame::Compressed { .. } => {
            let format = sniff(encoded)?;
            let (width, height) = image::ImageReader::with_format(
                Cursor::new(encoded),
                match format {
                    ImageFormat::Png => image::ImageFormat::Png,
                    ImageFormat::Jpeg => image::ImageFormat::Jpeg,
                },
            )
            .into_dimensions()
            .map_err(|e| format!("the compressed frame does not decode: {e}"))?;
            Ok(CameraSpec {
                name: name.into(),
                width,
                height,
                format,
            })
        }
    }
}

/// What the source said the frame was (`rgb8`, or the compressed `format` string).
pub(super) fn source_encoding(frame: &Frame) -> String {
    match frame {
        Frame::Raw { encoding, .. } => encoding.clone(),
        Frame::Compressed { format, .. } => format.clone(),
        Frame::Pending(_) => String::new(),
    }
}

fn sniff(data: &[u8]) -> Result<ImageFormat, String> {
    if data.starts_with(b"\x89PNG\r\n\x1a\n") {
        Ok(ImageFormat::Png)
    } else if data.starts_with(&[0xFF, 0xD8, 0xFF]) {
        Ok(ImageFormat::Jpeg)
    } else {
        Err("the compressed frame is neither PNG nor JPEG".into())
    }
}

/// Raw pixels as tightly packed RGB.
fn to_rgb(
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data: &[u8],
) -> Result<Vec<u8>, String> {
    let channels = match encoding {
        "rgb8" | "bgr8" | "8UC3" => 3,
        "rgba8" | "bgra8" | "8UC4" => 4,
        "mono8" | "8UC1" => 1,
        other => {
            return Err(format!(
                "image encoding {other:?} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)"
            ))
        }
    };
    let (w, h, step) = (width as usize, height as usize, step as usize);
    if w == 0 || h == 0 {
        return Err(format!("image is {width}x{height}"));
    }
    if step < w * channels {
        return Err(format!(
            "step {step} is less than width {width} x {channels} bytes"
        ));
    }
    let need = step * (h - 1) + w * channels;
    if data.len() < need {
        return Err(format!(
            "data has {} bytes, {height} rows of step {step} need {need}",
            data.len()
        ));
    }
    let mut out = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        let line = &data[row * step..row * step + w * channels];
        match encoding {
            "rgb8" | "8UC3" => out.extend_from_slice(line),
            "bgr8" => line
                .chunks_exact(3)
                .for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            "rgba8" | "8UC4" => line
                .chunks_exact(4)
                .for_each(|p| out.extend_from_slice(&p[..3])),
            "bgra8" => line
                .chunks_exact(4)
                .for_each(|p| out.extend_from_slice(&[p[2], p[1], p[0]])),
            _ => line.iter().for_each(|&v| out.extend_from_slice(&[v, v, v])),
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bgr_and_mono_become_rgb_and_strided_rows_are_cut() {
        // 2x1 bgr8 with a padded step of 8.
        let data = [1, 2, 3, 4, 5, 6, 0, 0];
        assert_eq!(
            to_rgb(2, 1, "bgr8", 8, &data).unwrap(),
            vec![3, 2, 1, 6, 5, 4]
        );
        assert_eq!(
            to_rgb(2, 1, "mono8", 2, &[7, 9]).unwrap(),
            vec![7, 7, 7, 9, 9, 9]
        );
        assert!(to_rgb(2, 1, "16UC1", 4, &[0; 4])
            .unwrap_err()
            .contains("16UC1"));
        assert!(to_rgb(2, 2, "rgb8", 6, &[0; 7])
            .unwrap_err()
            .contains("data has 7 bytes"));
    }
}
