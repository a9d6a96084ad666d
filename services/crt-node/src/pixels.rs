//! Pixel layout conversions between the wire (RGB8, row-major, interleaved) and the model
//! (float32 NCHW in [0, 1]), and the bilinear resize used when a frame's size is not one the
//! model accepts. All of them write into caller-owned buffers so the node reuses its buffers
//! from frame to frame.

/// Appends one RGB8 image as a CHW plane triple in [0, 1] to `dst` (one batch entry).
///
/// One pass over the image per plane, each appending a contiguous run: no zero-filling of the
/// buffer first, and a loop the compiler vectorizes. Division, not a multiply by 1/255: the Python
/// restorer divides, and the two agree bit for bit.
pub fn rgb8_to_chw(src: &[u8], dst: &mut Vec<f32>) {
    dst.reserve(src.len());
    for channel in 0..3 {
        dst.extend(
            src.chunks_exact(3)
                .map(|rgb| f32::from(rgb[channel]) / 255.0),
        );
    }
}

/// Writes one CHW [0, 1] image back as RGB8, clamping and rounding. NaN becomes 0.
pub fn chw_to_rgb8(src: &[f32], dst: &mut [u8]) {
    let pixels = dst.len() / 3;
    let (red, rest) = src.split_at(pixels);
    let (green, blue) = rest.split_at(pixels);
    for (rgb, ((&r, &g), &b)) in dst.chunks_exact_mut(3).zip(red.iter().zip(green).zip(blue)) {
        rgb[0] = to_u8(r);
        rgb[1] = to_u8(g);
        rgb[2] = to_u8(b);
    }
}

/// `(value * 255).round().clamp(0, 255)` as u8, NaN to 0: rounding half away from zero, which the
/// Python restorer reproduces. Written so that a loop of it vectorizes on the x86-64 baseline:
/// no `f32::round` (a call into libm per value) and no saturating float-to-int cast (scalar
/// code). `max` maps NaN to 0 and, with `min`, puts the value in [0, 255], where truncation is
/// the floor and `value - floor` is exact.
#[inline]
#[allow(clippy::manual_clamp)] // `clamp` keeps NaN, which the unchecked cast below must not see
fn to_u8(value: f32) -> u8 {
    let scaled = (value * 255.0).max(0.0).min(255.0);
    // SAFETY: `scaled` is finite and in [0, 255] (NaN became 0 above), so it fits an i32.
    let floor = unsafe { scaled.to_int_unchecked::<i32>() };
    let rounded = floor + i32::from(scaled - floor as f32 >= 0.5);
    rounded as u8
}

/// Bilinear resize of an RGB8 image (pixel-centre aligned, like OpenCV's INTER_LINEAR).
/// `dst` is resized to `dst_w * dst_h * 3`.
pub fn resize_rgb8(
    src: &[u8],
    src_w: usize,
    src_h: usize,
    dst: &mut Vec<u8>,
    dst_w: usize,
    dst_h: usize,
) {
    dst.resize(dst_w * dst_h * 3, 0);
    if src_w == dst_w && src_h == dst_h {
        dst.copy_from_slice(src);
        return;
    }
    let scale_x = src_w as f32 / dst_w as f32;
    let scale_y = src_h as f32 / dst_h as f32;
    for y in 0..dst_h {
        let (y0, y1, fy) = sample_axis(y, scale_y, src_h);
        for x in 0..dst_w {
            let (x0, x1, fx) = sample_axis(x, scale_x, src_w);
            for c in 0..3 {
                let at = |yy: usize, xx: usize| f32::from(src[(yy * src_w + xx) * 3 + c]);
                let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
                let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
                dst[(y * dst_w + x) * 3 + c] = (top * (1.0 - fy) + bottom * fy).round() as u8;
            }
        }
    }
}

/// The two source indices around destination index `i` and the weight of the second.
fn sample_axis(i: usize, scale: f32, len: usize) -> (usize, usize, f32) {
    let position = ((i as f32 + 0.5) * scale - 0.5).max(0.0);
    let lower = (position.floor() as usize).min(len - 1);
    let upper = (lower + 1).min(len - 1);
    (lower, upper, position - lower as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb8_round_trips_through_chw_exactly() {
        let src: Vec<u8> = (0..=255u8).cycle().take(4 * 3 * 3).collect();
        let mut planes = Vec::new();
        rgb8_to_chw(&src, &mut planes);
        assert_eq!(planes.len(), src.len());
        // Plane layout: all reds, then all greens, then all blues.
        assert_eq!(planes[0], f32::from(src[0]) / 255.0);
        assert_eq!(planes[12], f32::from(src[1]) / 255.0);
        assert_eq!(planes[24], f32::from(src[2]) / 255.0);
        let mut back = vec![0; src.len()];
        chw_to_rgb8(&planes, &mut back);
        assert_eq!(back, src);
    }

    #[test]
    fn batch_entries_append() {
        let mut planes = Vec::new();
        rgb8_to_chw(&[255, 0, 0], &mut planes);
        rgb8_to_chw(&[0, 0, 255], &mut planes);
        assert_eq!(planes, vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }

    /// The arithmetic `to_u8` replaces, kept as the reference it must equal.
    fn to_u8_by_round(value: f32) -> u8 {
        (value * 255.0).round().clamp(0.0, 255.0) as u8
    }

    #[test]
    fn fast_rounding_equals_round_half_away_from_zero() {
        // Every float near each representable half, the ends, and a dense sweep beyond them.
        let mut values = vec![
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            0.0,
            1.0,
            -1e-9,
        ];
        for k in 0..=256 {
            let half = (k as f32 - 0.5) / 255.0;
            let first = half.to_bits().saturating_sub(64);
            values.extend((first..first + 128).map(f32::from_bits));
        }
        values.extend((-2000..300_000).map(|i| i as f32 * 4.1e-6));
        for value in values {
            assert_eq!(to_u8(value), to_u8_by_round(value), "{value:e}");
        }
    }

    #[test]
    fn a_large_image_converts_like_single_pixels() {
        // Each pixel converted alone as the reference.
        let pixels = 3 * 512 + 77;
        let src: Vec<u8> = (0..3 * pixels).map(|i| (i * 7 % 256) as u8).collect();
        let mut planes = Vec::new();
        rgb8_to_chw(&src, &mut planes);
        for (p, rgb) in src.chunks_exact(3).enumerate() {
            for c in 0..3 {
                assert_eq!(
                    planes[c * pixels + p].to_bits(),
                    (f32::from(rgb[c]) / 255.0).to_bits()
                );
            }
        }
        let shifted: Vec<f32> = planes.iter().map(|v| v * 0.9 + 0.03).collect();
        let mut back = vec![0; src.len()];
        chw_to_rgb8(&shifted, &mut back);
        for (p, rgb) in back.chunks_exact(3).enumerate() {
            for c in 0..3 {
                assert_eq!(rgb[c], to_u8_by_round(shifted[c * pixels + p]));
            }
        }
    }

    #[test]
    fn out_of_range_values_are_clamped_and_nan_is_black() {
        let mut out = [9u8; 3];
        chw_to_rgb8(&[-0.5, 1.7, f32::NAN], &mut out);
        assert_eq!(out, [0, 255, 0]);
    }

    #[test]
    fn resizing_to_the_same_size_copies() {
        let src: Vec<u8> = (0..2 * 2 * 3).map(|v| v as u8 * 10).collect();
        let mut dst = Vec::new();
        resize_rgb8(&src, 2, 2, &mut dst, 2, 2);
        assert_eq!(dst, src);
    }

    #[test]
    fn a_flat_image_stays_flat_at_any_size() {
        let src = [77u8; 5 * 3 * 3];
        let mut dst = Vec::new();
        resize_rgb8(&src, 5, 3, &mut dst, 8, 7);
        assert_eq!(dst.len(), 8 * 7 * 3);
        assert!(dst.iter().all(|&v| v == 77));
    }

    #[test]
    fn upscaling_interpolates_between_neighbours() {
        // Two pixels, black and white, stretched to four: the ends stay, the middle blends.
        let src = [0, 0, 0, 200, 200, 200];
        let mut dst = Vec::new();
        resize_rgb8(&src, 2, 1, &mut dst, 4, 1);
        let reds: Vec<u8> = dst.chunks(3).map(|p| p[0]).collect();
        assert_eq!(reds, vec![0, 50, 150, 200]);
    }
}
