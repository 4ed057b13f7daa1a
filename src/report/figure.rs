//! What every figure shares: the output format chosen by the file extension (SVG or PNG), the
//! embedded font, and drawing into memory first so a figure lands on disk atomically (a failed
//! or interrupted `render` never leaves half an image over the previous one).

use super::{write_atomic, ReportError};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// Errors of drawing and saving a figure.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    #[error(
        "--out `{path}`: the figure format comes from the extension, which must be .svg or .png"
    )]
    Format { path: String },
    #[error("drawing `{path}`: {reason}")]
    Draw { path: String, reason: String },
    #[error(transparent)]
    Write(#[from] ReportError),
}

/// Output formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Svg,
    Png,
}

impl Format {
    /// The format of `path`, from its extension (case-insensitive).
    pub fn of(path: &Path) -> Result<Self, FigureError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("svg") => Ok(Format::Svg),
            Some("png") => Ok(Format::Png),
            _ => Err(FigureError::Format {
                path: path.display().to_string(),
            }),
        }
    }
}

/// The font family every figure uses; registered once with the embedded DejaVu Sans.
pub const FONT: &str = "sans-serif";

pub(crate) fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded bytes are a valid TrueType font; a failure here would be a packaging bug,
        // and text drawing then reports a font error instead of panicking.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// Pixel size (width, height); in SVG the same numbers are user units.
    fn size(&self) -> (u32, u32);
    /// Draws onto `root`, which is already filled white.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// Draws `fig` and writes it to `out` (format from the extension), atomically.
pub fn save<F: Figure>(fig: &F, out: &Path) -> Result<(), FigureError> {
    let format = Format::of(out)?;
    ensure_font();
    let size = fig.size();
    let draw_err = |reason: String| FigureError::Draw {
        path: out.display().to_string(),
        reason,
    };
    let bytes = match format {
        Format::Svg => {
            let mut s = String::new();
            {
                let root = SVGBackend::with_string(&mut s, size).into_drawing_area();
                root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
                fig.draw(&root).map_err(draw_err)?;
                root.present().map_err(|e| draw_err(e.to_string()))?;
            }
            s.into_bytes()
        }
        Format::Png => {
            let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
            {
                let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
                root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
                fig.draw(&root).map_err(draw_err)?;
                root.present().map_err(|e| draw_err(e.to_string()))?;
            }
            encode_png(&rgb, size).map_err(|e| draw_err(e.to_string()))?
        }
    };
    write_atomic(out, &bytes)?;
    Ok(())
}

fn encode_png(rgb: &[u8], (w, h): (u32, u32)) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // Figures are flat colours and lines: the best filter/compression keeps committed PNGs small.
        enc.set_compression(png::Compression::High);
        let mut w = enc.write_header()?;
        w.write_image_data(rgb)?;
    }
    Ok(out)
}

/// Distinct, colour-blind-friendly series colours (Tableau 10), cycled.
pub fn series_color(i: usize) -> RGBColor {
    const C: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    C[i % C.len()]
}

/// Turns any plotters drawing error into the `String` that [`Figure::draw`] returns.
pub fn de<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}
