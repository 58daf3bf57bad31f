//! The evaluators' image preprocessing, applied to the env's 256×256 frames (already rotated
//! 180° as both evaluators rotate them).

use faultgrid_env::Image;
use image::imageops::FilterType;
use image::{ImageBuffer, Rgb, RgbImage};

/// The policy input size of both pi0/pi0.5 and OpenVLA-OFT.
pub const POLICY_SIZE: usize = 224;

fn to_rgb(img: &Image) -> RgbImage {
    ImageBuffer::<Rgb<u8>, _>::from_raw(img.width as u32, img.height as u32, img.rgb.clone())
        .expect("BUG: Image holds width × height × 3 bytes")
}

fn from_rgb(img: RgbImage) -> Image {
    Image {
        width: img.width() as usize,
        height: img.height() as usize,
        rgb: img.into_raw(),
    }
}

/// openpi's `image_tools.resize_with_pad(img, 224, 224)` then `convert_to_uint8`: resize
/// bilinearly (PIL's `Image.BILINEAR`, which widens its kernel when downscaling) to fit the
/// target keeping the aspect ratio, and centre it on black padding. Square LIBERO frames need no
/// padding.
pub fn openpi_resize_with_pad(img: &Image, size: usize) -> Image {
    let (w, h) = (img.width as f64, img.height as f64);
    let ratio = (w / size as f64).max(h / size as f64);
    let (rw, rh) = ((w / ratio) as u32, (h / ratio) as u32);
    let resized = image::imageops::resize(&to_rgb(img), rw, rh, FilterType::Triangle);
    if (rw as usize, rh as usize) == (size, size) {
        return from_rgb(resized);
    }
    let mut out = RgbImage::new(size as u32, size as u32);
    let (px, py) = ((size as u32 - rw) / 2, (size as u32 - rh) / 2);
    image::imageops::replace(&mut out, &resized, px as i64, py as i64);
    from_rgb(out)
}

/// OpenVLA-OFT's `resize_image_for_policy`: a JPEG round trip (as the RLDS training images were
/// stored), then a Lanczos3 resize to `size × size`, rounded and clipped to uint8.
pub fn oft_resize(img: &Image, size: usize) -> Image {
    let mut jpeg = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95);
    to_rgb(img)
        .write_with_encoder(encoder)
        .expect("BUG: encoding an in-memory RGB image to JPEG cannot fail");
    let decoded = image::load_from_memory_with_format(&jpeg, image::ImageFormat::Jpeg)
        .expect("BUG: decoding the JPEG we just encoded")
        .to_rgb8();
    from_rgb(image::imageops::resize(
        &decoded,
        size as u32,
        size as u32,
        FilterType::Lanczos3,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient() -> Image {
        let mut img = Image::new(256, 256);
        for r in 0..256 {
            for c in 0..256 {
                let i = 3 * (r * 256 + c);
                img.rgb[i] = r as u8;
                img.rgb[i + 1] = c as u8;
                img.rgb[i + 2] = 128;
            }
        }
        img
    }

    #[test]
    fn both_resizes_give_224_rgb_and_keep_orientation() {
        for out in [
            openpi_resize_with_pad(&gradient(), 224),
            oft_resize(&gradient(), 224),
        ] {
            assert_eq!(
                (out.width, out.height, out.rgb.len()),
                (224, 224, 224 * 224 * 3)
            );
            // Red grows down the rows, green along the columns.
            assert!(out.pixel(200, 10)[0] > out.pixel(10, 10)[0] + 150);
            assert!(out.pixel(10, 200)[1] > out.pixel(10, 10)[1] + 150);
        }
    }

    #[test]
    fn openpi_pads_a_wide_image_with_black() {
        let out = openpi_resize_with_pad(&Image::new(448, 224), 224);
        assert_eq!((out.width, out.height), (224, 224));
        let wide = Image {
            width: 448,
            height: 224,
            rgb: vec![255; 448 * 224 * 3],
        };
        let out = openpi_resize_with_pad(&wide, 224);
        assert_eq!(out.pixel(0, 100), [0, 0, 0]);
        assert_eq!(out.pixel(112, 100), [255, 255, 255]);
    }
}
