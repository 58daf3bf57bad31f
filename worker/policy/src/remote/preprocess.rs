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
///
/// The evaluator does it in TensorFlow: `tf.image.encode_jpeg` (libjpeg-turbo, quality 95,
/// 4:2:0, accurate integer DCT), `tf.io.decode_image` (which decodes with libjpeg's *fast*
/// integer IDCT and fancy upsampling), `tf.image.resize(..., "lanczos3", antialias=True)`. The
/// round trip here is the same libjpeg code ([`jpeg_round_trip`]); the resize is `image`'s
/// Lanczos3, which widens its kernel when downscaling as TF's antialiased one does. Measured
/// against TensorFlow 2.21 on LIBERO frames (`worker/REMOTE.md`): the round trip is
/// bit-identical, the whole pipeline within ±1 on a few pixels.
pub fn oft_resize(img: &Image, size: usize) -> Image {
    let decoded = jpeg_round_trip(img);
    from_rgb(image::imageops::resize(
        &to_rgb(&decoded),
        size as u32,
        size as u32,
        FilterType::Lanczos3,
    ))
}

/// `tf.io.decode_image(tf.image.encode_jpeg(img))`: [`jpeg_encode`], then [`jpeg_decode_fast`].
pub fn jpeg_round_trip(img: &Image) -> Image {
    jpeg_decode_fast(&jpeg_encode(img))
}

/// `tf.image.encode_jpeg(img)`: libjpeg-turbo's encoder at quality 95 with 4:2:0 chroma (the same
/// scan data as TensorFlow's and Pillow's `quality=95`).
pub fn jpeg_encode(img: &Image) -> Vec<u8> {
    let mut c = mozjpeg::Compress::new(mozjpeg::ColorSpace::JCS_RGB);
    c.set_fastest_defaults(); // libjpeg-turbo's settings: no trellis, Annex K tables
    c.set_size(img.width, img.height);
    c.set_quality(95.0);
    c.set_chroma_sampling_pixel_sizes((2, 2), (2, 2));
    let mut started = c
        .start_compress(Vec::new())
        .expect("BUG: compressing to memory cannot fail");
    started
        .write_scanlines(&img.rgb)
        .expect("BUG: an RGB buffer of the declared size");
    started
        .finish()
        .expect("BUG: compressing to memory cannot fail")
}

/// `tf.io.decode_image(jpeg)`: libjpeg's fast integer IDCT and fancy upsampling, to RGB.
pub fn jpeg_decode_fast(jpeg: &[u8]) -> Image {
    let mut d = mozjpeg::Decompress::new_mem(jpeg).expect("BUG: a JPEG we made");
    d.dct_method(mozjpeg::DctMethod::IntegerFast);
    d.do_fancy_upsampling(true);
    let (width, height) = d.size();
    let mut started = d.rgb().expect("BUG: a JPEG we made");
    let rgb: Vec<u8> = started.read_scanlines().expect("BUG: a JPEG we made");
    started.finish().expect("BUG: a JPEG we made");
    Image { width, height, rgb }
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
