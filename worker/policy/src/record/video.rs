//! Episode videos: both LIBERO cameras side by side with a caption bar, encoded to H.264 by
//! OpenH264 and put in an MP4 container, a format every browser plays.
//!
//! A frame is [`FRAME_WIDTH`] × [`FRAME_HEIGHT`]: `agentview` on the left, the wrist camera on the
//! right (both as the policy sees them, 256 × 256), and under them [`CAPTION_LINES`] lines of
//! 8 × 8 text. The encoder is deterministic, so the same frames give the same bytes.

use bytes::Bytes;
use faultgrid_env::render::Image;
use font8x8::UnicodeFonts;
use openh264::OpenH264API;
use openh264::encoder::{Encoder, EncoderConfig, FrameRate, QpRange, RateControlMode, UsageType};
use openh264::formats::{RgbSliceU8, YUVBuffer};

use crate::error::WorkerError;

/// One camera's side in pixels.
pub const CAMERA: usize = faultgrid_env::env::CAMERA_SIZE;

/// Frame width: two cameras.
pub const FRAME_WIDTH: usize = 2 * CAMERA;

/// Caption lines under the cameras.
pub const CAPTION_LINES: usize = 3;

/// Caption bar height: 10 px per line plus a margin, rounded to H.264's 16-pixel macroblocks.
pub const CAPTION_HEIGHT: usize = 32;

/// Frame height.
pub const FRAME_HEIGHT: usize = CAMERA + CAPTION_HEIGHT;

/// Characters per caption line (8 px each).
pub const CAPTION_CHARS: usize = FRAME_WIDTH / 8;

/// Milliseconds per control step: LIBERO controls at 20 Hz.
pub const STEP_MS: u32 = 50;

fn err(what: &str, e: impl std::fmt::Display) -> WorkerError {
    WorkerError::Record(format!("{what}: {e}"))
}

/// An RGB frame of [`FRAME_WIDTH`] × [`FRAME_HEIGHT`]: the two cameras and the caption.
pub fn compose(agentview: &Image, wrist: &Image, caption: &[String]) -> Vec<u8> {
    let mut rgb = vec![0u8; FRAME_WIDTH * FRAME_HEIGHT * 3];
    for (k, img) in [agentview, wrist].into_iter().enumerate() {
        debug_assert_eq!((img.width, img.height), (CAMERA, CAMERA));
        for r in 0..CAMERA.min(img.height) {
            let src = &img.rgb[3 * r * img.width..3 * (r * img.width + CAMERA.min(img.width))];
            let at = 3 * (r * FRAME_WIDTH + k * CAMERA);
            rgb[at..at + src.len()].copy_from_slice(src);
        }
    }
    // A dark grey bar, so black text backgrounds read as a caption.
    for px in rgb[3 * CAMERA * FRAME_WIDTH..].chunks_exact_mut(3) {
        px.copy_from_slice(&[24, 24, 28]);
    }
    for (line, text) in caption.iter().take(CAPTION_LINES).enumerate() {
        draw_text(&mut rgb, 4, CAMERA + 2 + 10 * line, text, [235, 235, 235]);
    }
    rgb
}

/// Draws `text` (ASCII; anything else as `?`) at pixel `(x, y)` in 8 × 8 glyphs, clipped to the
/// frame's width.
fn draw_text(rgb: &mut [u8], x: usize, y: usize, text: &str, color: [u8; 3]) {
    for (i, ch) in text.chars().enumerate() {
        let x0 = x + 8 * i;
        if x0 + 8 > FRAME_WIDTH {
            break;
        }
        let glyph = font8x8::BASIC_FONTS
            .get(ch)
            .or_else(|| font8x8::BASIC_FONTS.get('?'))
            .expect("BUG: the basic font has '?'");
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    let at = 3 * ((y + row) * FRAME_WIDTH + x0 + col);
                    rgb[at..at + 3].copy_from_slice(&color);
                }
            }
        }
    }
}

/// Frames in, an MP4 out.
pub struct VideoWriter {
    encoder: Encoder,
    yuv: YUVBuffer,
    width: usize,
    height: usize,
    /// Milliseconds one `push` step lasts.
    step_ms: u32,
    sps: Option<Vec<u8>>,
    pps: Option<Vec<u8>>,
    /// (start in ms, duration in ms, sync, AVCC bytes).
    samples: Vec<(u64, u32, bool, Vec<u8>)>,
    at_ms: u64,
}

impl VideoWriter {
    /// An encoder for [`compose`]d frames `stride` control steps apart.
    pub fn new(stride: u32) -> Result<VideoWriter, WorkerError> {
        VideoWriter::sized(FRAME_WIDTH, FRAME_HEIGHT, STEP_MS, stride)
    }

    /// An encoder for `width` × `height` RGB frames (both multiples of 16) whose `push` steps
    /// last `step_ms` milliseconds each, usually `stride` steps apart (the encoder's rate hint).
    pub fn sized(
        width: usize,
        height: usize,
        step_ms: u32,
        stride: u32,
    ) -> Result<VideoWriter, WorkerError> {
        if !width.is_multiple_of(16) || !height.is_multiple_of(16) || width == 0 || height == 0 {
            return Err(WorkerError::Record(format!(
                "a {width} × {height} video: both sides must be positive multiples of 16"
            )));
        }
        let fps = 1000.0 / (step_ms.max(1) * stride.max(1)) as f32;
        let config = EncoderConfig::new()
            .usage_type(UsageType::CameraVideoRealTime)
            // Constant quality, no rate control: every frame is kept (a skipped one would leave
            // a hole in the episode) and sharp enough to read the caption.
            .rate_control_mode(RateControlMode::Off)
            .qp(QpRange::new(22, 28))
            .max_frame_rate(FrameRate::from_hz(fps))
            .skip_frames(false);
        let encoder = Encoder::with_api_config(OpenH264API::from_source(), config)
            .map_err(|e| err("starting the H.264 encoder", e))?;
        Ok(VideoWriter {
            encoder,
            yuv: YUVBuffer::new(width, height),
            width,
            height,
            step_ms: step_ms.max(1),
            sps: None,
            pps: None,
            samples: Vec::new(),
            at_ms: 0,
        })
    }

    /// Frames encoded so far.
    pub fn frames(&self) -> u32 {
        self.samples.len() as u32
    }

    /// Encodes one frame (RGB, the writer's size) shown for `steps` steps.
    pub fn push(&mut self, rgb: &[u8], steps: u32) -> Result<(), WorkerError> {
        if rgb.len() != 3 * self.width * self.height {
            return Err(WorkerError::Record(format!(
                "a frame of {} bytes for a {} × {} video",
                rgb.len(),
                self.width,
                self.height
            )));
        }
        self.yuv
            .read_rgb8(RgbSliceU8::new(rgb, (self.width, self.height)));
        let annex_b = self
            .encoder
            .encode(&self.yuv)
            .map_err(|e| err("encoding a frame", e))?
            .to_vec();
        let mut sample = Vec::with_capacity(annex_b.len());
        let mut sync = false;
        for nal in nal_units(&annex_b) {
            match nal[0] & 0x1f {
                7 => self.sps = Some(nal.to_vec()),
                8 => self.pps = Some(nal.to_vec()),
                t => {
                    sync |= t == 5;
                    sample.extend_from_slice(&(nal.len() as u32).to_be_bytes());
                    sample.extend_from_slice(nal);
                }
            }
        }
        let duration = self.step_ms * steps.max(1);
        self.samples.push((self.at_ms, duration, sync, sample));
        self.at_ms += u64::from(duration);
        Ok(())
    }

    /// The MP4 file.
    pub fn finish(self) -> Result<Vec<u8>, WorkerError> {
        let (Some(sps), Some(pps)) = (self.sps, self.pps) else {
            return Err(WorkerError::Record(
                "no frames were encoded (the encoder gave no SPS/PPS)".into(),
            ));
        };
        let brand = |s: &str| s.parse::<mp4::FourCC>().expect("BUG: four ASCII letters");
        let config = mp4::Mp4Config {
            major_brand: brand("isom"),
            minor_version: 512,
            compatible_brands: ["isom", "iso2", "avc1", "mp41"].map(brand).to_vec(),
            timescale: 1000,
        };
        let mut out = mp4::Mp4Writer::write_start(std::io::Cursor::new(Vec::new()), &config)
            .map_err(|e| err("writing the MP4 header", e))?;
        out.add_track(&mp4::TrackConfig {
            track_type: mp4::TrackType::Video,
            timescale: 1000,
            language: "und".into(),
            media_conf: mp4::MediaConfig::AvcConfig(mp4::AvcConfig {
                width: self.width as u16,
                height: self.height as u16,
                seq_param_set: sps,
                pic_param_set: pps,
            }),
        })
        .map_err(|e| err("adding the video track", e))?;
        for (start_time, duration, is_sync, bytes) in self.samples {
            out.write_sample(
                1,
                &mp4::Mp4Sample {
                    start_time,
                    duration,
                    rendering_offset: 0,
                    is_sync,
                    bytes: Bytes::from(bytes),
                },
            )
            .map_err(|e| err("writing a frame", e))?;
        }
        out.write_end().map_err(|e| err("finishing the MP4", e))?;
        Ok(out.into_writer().into_inner())
    }
}

/// The NAL units of an Annex B stream, start codes removed.
fn nal_units(stream: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= stream.len() {
        if stream[i] == 0 && stream[i + 1] == 0 && stream[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let ends: Vec<usize> = starts
        .iter()
        .skip(1)
        .map(|&s| {
            // The next unit's start code, with its optional leading zero byte.
            let mut e = s - 3;
            while e > 0 && stream[e - 1] == 0 {
                e -= 1;
            }
            e
        })
        .chain(std::iter::once(stream.len()))
        .collect();
    starts
        .into_iter()
        .zip(ends)
        .map(move |(s, e)| &stream[s..e])
        .filter(|nal| !nal.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn annex_b_splits_into_units_without_start_codes() {
        let stream = [
            0, 0, 0, 1, 0x67, 1, 2, 0, 0, 1, 0x68, 3, 0, 0, 0, 1, 0x65, 4, 5, 0,
        ];
        let units: Vec<&[u8]> = nal_units(&stream).collect();
        assert_eq!(
            units,
            vec![&[0x67, 1, 2][..], &[0x68, 3][..], &[0x65, 4, 5, 0][..]]
        );
    }

    #[test]
    fn frames_encode_to_an_mp4_with_one_sample_each() {
        let cam = Image::new(CAMERA, CAMERA);
        let mut w = VideoWriter::new(4).unwrap();
        for i in 0..5 {
            let rgb = compose(&cam, &cam, &[format!("step {i}")]);
            w.push(&rgb, 4).unwrap();
        }
        let mp4 = w.finish().unwrap();
        let reader =
            mp4::Mp4Reader::read_header(std::io::Cursor::new(&mp4), mp4.len() as u64).unwrap();
        let track = reader.tracks().get(&1).unwrap();
        assert_eq!(track.sample_count(), 5);
        assert_eq!(track.width() as usize, FRAME_WIDTH);
        assert_eq!(track.height() as usize, FRAME_HEIGHT);
        assert_eq!(reader.duration().as_millis(), 5 * 4 * 50);
    }
}
