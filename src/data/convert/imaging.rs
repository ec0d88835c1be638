//! Image messages and HDF5 rows → the JPEG files of a GNM folder: decode by encoding, centre
//! crop to an aspect ratio and resize as the dataset's GNM script does, or copy a JPEG
//! byte for byte when nothing is to change.

use std::path::Path;

use image::codecs::jpeg::JpegEncoder;
use image::imageops::FilterType;
use image::{ImageFormat, RgbImage};

use super::msgs::ImageMsg;

/// What each frame goes through before it is written.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageOptions {
    /// Centre crop to this width:height first (SCAND: 4:3); None keeps the frame.
    pub crop_aspect: Option<(u32, u32)>,
    /// Then resize to (width, height); None keeps the size.
    pub resize: Option<(u32, u32)>,
    /// JPEG quality of re-encoded frames.
    pub quality: u8,
}

impl ImageOptions {
    fn keeps_pixels(&self) -> bool {
        self.crop_aspect.is_none() && self.resize.is_none()
    }
}

/// Raw encodings the converter decodes (bytes per pixel, channel order).
pub const RAW_ENCODINGS: [&str; 5] = ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"];

/// Whether the message can be decoded; the error says what it is instead.
pub fn check_supported(msg: &ImageMsg<'_>) -> Result<(), String> {
    match msg {
        ImageMsg::Raw { encoding, .. } => {
            if RAW_ENCODINGS.contains(&encoding.as_str()) {
                Ok(())
            } else {
                Err(format!(
                    "unsupported encoding '{encoding}' (supported: {})",
                    RAW_ENCODINGS.join(", ")
                ))
            }
        }
        ImageMsg::Compressed { format, data } => match image::guess_format(data) {
            Ok(ImageFormat::Jpeg | ImageFormat::Png) => Ok(()),
            _ => Err(format!(
                "unsupported compressed format '{format}' (the data is neither JPEG nor PNG)"
            )),
        },
    }
}

/// Decode an image message to RGB.
pub fn decode(msg: &ImageMsg<'_>) -> Result<RgbImage, String> {
    check_supported(msg)?;
    match msg {
        ImageMsg::Raw {
            width,
            height,
            encoding,
            step,
            data,
            ..
        } => {
            let (w, h, step) = (*width as usize, *height as usize, *step as usize);
            let bpp = match encoding.as_str() {
                "rgb8" | "bgr8" => 3,
                "rgba8" | "bgra8" => 4,
                _ => 1,
            };
            if step < w * bpp || data.len() < step * h.saturating_sub(1) + w * bpp {
                return Err(format!(
                    "{w}×{h} {encoding} needs step ≥ {} and {} bytes; has step {step}, {} bytes",
                    w * bpp,
                    step * h,
                    data.len()
                ));
            }
            let bgr = encoding.starts_with("bgr");
            let mut img = RgbImage::new(*width, *height);
            for (y, row) in img.rows_mut().enumerate() {
                let src = &data[y * step..y * step + w * bpp];
                for (px, s) in row.zip(src.chunks_exact(bpp)) {
                    px.0 = match (bpp, bgr) {
                        (1, _) => [s[0]; 3],
                        (_, true) => [s[2], s[1], s[0]],
                        (_, false) => [s[0], s[1], s[2]],
                    };
                }
            }
            Ok(img)
        }
        ImageMsg::Compressed { data, .. } => image::load_from_memory(data)
            .map(|i| i.to_rgb8())
            .map_err(|e| format!("cannot decode the compressed image: {e}")),
    }
}

/// Centre crop to `aspect` (width:height), then resize, as configured.
pub fn process(img: RgbImage, o: &ImageOptions) -> RgbImage {
    let mut img = img;
    if let Some((aw, ah)) = o.crop_aspect {
        let (w, h) = img.dimensions();
        // The larger side is cut: width to h·aw/ah, or height to w·ah/aw.
        let (cw, ch) = if (w as u64) * (ah as u64) > (h as u64) * (aw as u64) {
            (((h as u64 * aw as u64) / ah as u64) as u32, h)
        } else {
            (w, ((w as u64 * ah as u64) / aw as u64) as u32)
        };
        if (cw, ch) != (w, h) && cw > 0 && ch > 0 {
            img = image::imageops::crop_imm(&img, (w - cw) / 2, (h - ch) / 2, cw, ch).to_image();
        }
    }
    if let Some((w, h)) = o.resize {
        if img.dimensions() != (w, h) {
            img = image::imageops::resize(&img, w, h, FilterType::Triangle);
        }
    }
    img
}

/// Write a frame as JPEG: JPEG bytes that need no change are copied as they are (after a
/// header check), anything else is decoded, processed and encoded.
pub fn write_frame(path: &Path, msg: &ImageMsg<'_>, o: &ImageOptions) -> Result<(), String> {
    if let ImageMsg::Compressed { data, .. } = msg {
        if o.keeps_pixels() && image::guess_format(data).ok() == Some(ImageFormat::Jpeg) {
            image::ImageReader::with_format(std::io::Cursor::new(data), ImageFormat::Jpeg)
                .into_dimensions()
                .map_err(|e| format!("not a readable JPEG: {e}"))?;
            return std::fs::write(path, data).map_err(|e| format!("{}: {e}", path.display()));
        }
    }
    let img = process(decode(msg)?, o);
    let f = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    JpegEncoder::new_with_quality(std::io::BufWriter::new(f), o.quality)
        .encode_image(&img)
        .map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_encodings_decode_to_rgb() {
        let bgr = ImageMsg::Raw {
            width: 2,
            height: 1,
            encoding: "bgr8".into(),
            big_endian: false,
            step: 6,
            data: &[1, 2, 3, 4, 5, 6],
        };
        assert_eq!(decode(&bgr).unwrap().into_raw(), vec![3, 2, 1, 6, 5, 4]);
        let mono = ImageMsg::Raw {
            width: 1,
            height: 2,
            encoding: "mono8".into(),
            big_endian: false,
            step: 4, // padded rows
            data: &[9, 0, 0, 0, 7],
        };
        assert_eq!(decode(&mono).unwrap().into_raw(), vec![9, 9, 9, 7, 7, 7]);
        let depth = ImageMsg::Raw {
            width: 1,
            height: 1,
            encoding: "16UC1".into(),
            big_endian: false,
            step: 2,
            data: &[0, 0],
        };
        assert!(decode(&depth).unwrap_err().contains("16UC1"));
    }

    #[test]
    fn crop_to_four_thirds_then_resize() {
        let img = RgbImage::from_fn(16, 9, |x, _| image::Rgb([x as u8, 0, 0]));
        let o = ImageOptions {
            crop_aspect: Some((4, 3)),
            resize: None,
            quality: 90,
        };
        let c = process(img.clone(), &o);
        assert_eq!(c.dimensions(), (12, 9));
        assert_eq!(c.get_pixel(0, 0).0[0], 2); // (16 − 12) / 2 columns cut on the left
        let o = ImageOptions {
            resize: Some((8, 6)),
            ..o
        };
        assert_eq!(process(img, &o).dimensions(), (8, 6));
    }
}
