//! `acp-gpu view RUN --gif out.gif`: the episode as an animated GIF for papers and the README.
//! Frames are drawn by plotters into memory (the bitmap backend, the embedded font of every
//! figure), quantised and encoded by the `gif` crate, and the file lands atomically. The frame
//! count is bounded (`--gif-frames`, every `ceil(T / frames)`-th slot plus the last), so a long
//! episode gives a file of predictable size.

use super::{EpisodeView, ViewError};
use crate::report::figure::{ensure_font, series_color, FONT};
use crate::report::render::blues;
use plotters::prelude::*;
use std::path::Path;

/// The most frames a GIF may have.
pub const MAX_FRAMES: usize = 600;
/// Map side in pixels; the title strip is added on top.
const MAP_PX: u32 = 480;
const TITLE_PX: u32 = 40;

/// What was written.
#[derive(Debug, Clone)]
pub struct GifReport {
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub bytes: usize,
}

fn gif_err(out: &Path, reason: impl std::fmt::Display) -> ViewError {
    ViewError::Gif {
        path: out.display().to_string(),
        reason: reason.to_string(),
    }
}

/// The slots drawn: `0, s, 2s, ...` and always the last, at most `max_frames` + 1 of them.
pub fn frame_slots(slots: u32, max_frames: usize) -> Vec<u32> {
    let stride = (slots as usize).div_ceil(max_frames.max(1)).max(1) as u32;
    let mut v: Vec<u32> = (0..=slots).step_by(stride as usize).collect();
    if v.last() != Some(&slots) {
        v.push(slots);
    }
    v
}

/// Writes the animation of `ep` to `out` (a `.gif`), at most `max_frames` (+ the last) frames.
pub fn write_gif(ep: &EpisodeView, out: &Path, max_frames: usize) -> Result<GifReport, ViewError> {
    let is_gif = out
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("gif"));
    if !is_gif {
        return Err(gif_err(out, "the file must end in .gif"));
    }
    if max_frames == 0 || max_frames > MAX_FRAMES {
        return Err(gif_err(
            out,
            format!("--gif-frames {max_frames}: must be in 1..={MAX_FRAMES}"),
        ));
    }
    ensure_font();
    let (w, h) = (MAP_PX, MAP_PX + TITLE_PX);
    let slots = frame_slots(ep.slots, max_frames);
    // Coverage counts c_k(t) * t from the per-slot links (a PoI with a link is covered).
    let mut cov = vec![vec![0u32; ep.k]; ep.slots as usize + 1];
    for (t, links) in ep.links.iter().enumerate() {
        let prev = cov[t].clone();
        for (j, (c, group)) in cov[t + 1].iter_mut().zip(links.split(',')).enumerate() {
            *c = prev[j] + u32::from(!group.is_empty());
        }
    }
    let mut bytes = Vec::new();
    {
        let mut enc = ::gif::Encoder::new(&mut bytes, w as u16, h as u16, &[])
            .map_err(|e| gif_err(out, e))?;
        enc.set_repeat(::gif::Repeat::Infinite)
            .map_err(|e| gif_err(out, e))?;
        let mut rgb = vec![0u8; (w * h * 3) as usize];
        for (f, &t) in slots.iter().enumerate() {
            rgb.fill(255);
            draw_frame(ep, &cov[t as usize], t, &mut rgb, (w, h)).map_err(|e| gif_err(out, e))?;
            // Speed 10: NeuQuant's usual trade-off; flat map colours quantise well.
            let mut frame = ::gif::Frame::from_rgb_speed(w as u16, h as u16, &rgb, 10);
            // 8 cs a frame (12.5 frames/s); the last frame holds 2 s before the loop restarts.
            frame.delay = if f + 1 == slots.len() { 200 } else { 8 };
            enc.write_frame(&frame).map_err(|e| gif_err(out, e))?;
        }
    }
    crate::report::write_atomic(out, &bytes)?;
    Ok(GifReport {
        frames: slots.len(),
        width: w,
        height: h,
        bytes: bytes.len(),
    })
}

/// One frame: PoIs coloured by `c_k(t)`, trails up to `t`, `r_comm` circles, UAV-UAV links,
/// border clamps and lost links of slot `t` marked.
fn draw_frame(
    ep: &EpisodeView,
    cov: &[u32],
    t: u32,
    rgb: &mut [u8],
    size: (u32, u32),
) -> Result<(), String> {
    let root = BitMapBackend::with_buffer(rgb, size).into_drawing_area();
    let de = |e: DrawingAreaErrorKind<_>| e.to_string();
    let s = MAP_PX as f32 / ep.side.max(1.0);
    // Metres (0.1 m integers) to pixels, y up.
    let px = |x: i32, y: i32| -> (i32, i32) {
        (
            (x as f32 * 0.1 * s).round() as i32,
            TITLE_PX as i32 + MAP_PX as i32 - (y as f32 * 0.1 * s).round() as i32,
        )
    };
    let (acs, fair) = (ep.acs[t as usize], ep.fairness[t as usize]);
    root.draw(&Text::new(
        format!(
            "{} · slot {t}/{} · ACS {acs:.3} · fairness {fair:.3}",
            ep.policy, ep.slots
        ),
        (8, 12),
        (FONT, 15).into_font(),
    ))
    .map_err(de)?;
    let tf = t.max(1) as f32;
    for j in 0..ep.k {
        let c = if t == 0 { 0.0 } else { cov[j] as f32 / tf };
        let p = px(ep.pois[2 * j], ep.pois[2 * j + 1]);
        root.draw(&Circle::new(p, 4, blues(c).filled()))
            .map_err(de)?;
    }
    let pos = &ep.pos[t as usize];
    let uav = |i: usize| px(pos[2 * i], pos[2 * i + 1]);
    let r_comm = (ep.r_comm * s).round() as i32;
    if t > 0 {
        let pairs = &ep.uav_links[t as usize - 1];
        for pr in pairs.chunks(2) {
            let (a, b) = (uav(pr[0] as usize), uav(pr[1] as usize));
            root.draw(&PathElement::new(
                vec![a, b],
                BLACK.mix(0.35).stroke_width(1),
            ))
            .map_err(de)?;
        }
    }
    let flags = t
        .checked_sub(1)
        .map(|s| ep.flags[s as usize].as_bytes())
        .unwrap_or(&[]);
    for i in 0..ep.n {
        let col = series_color(i);
        let trail: Vec<(i32, i32)> = ep.pos[..=t as usize]
            .iter()
            .map(|p| px(p[2 * i], p[2 * i + 1]))
            .collect();
        root.draw(&PathElement::new(trail, col.stroke_width(2)))
            .map_err(de)?;
        root.draw(&Circle::new(uav(i), r_comm, col.mix(0.5).stroke_width(1)))
            .map_err(de)?;
        root.draw(&Circle::new(uav(i), 6, col.filled()))
            .map_err(de)?;
        let f = flags
            .get(i)
            .map(|&b| (b as char).to_digit(36).unwrap_or(0))
            .unwrap_or(0);
        if f & 1 != 0 {
            root.draw(&Circle::new(
                uav(i),
                10,
                RGBColor(255, 140, 0).stroke_width(3),
            ))
            .map_err(de)?;
        }
        if f & 2 != 0 {
            root.draw(&Circle::new(
                uav(i),
                13,
                RGBColor(220, 0, 0).stroke_width(3),
            ))
            .map_err(de)?;
        }
    }
    root.present().map_err(|e| e.to_string())
}
