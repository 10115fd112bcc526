//! 8-bit RGB PNG output, shared by every picture the project draws (scene
//! previews, loss curves).

use std::path::Path;

use anyhow::{Context, ensure};

/// Writes `pixels` (row-major, `width * height` RGB triplets) as an 8-bit RGB PNG.
pub fn write_rgb(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[[u8; 3]],
) -> anyhow::Result<()> {
    ensure!(
        pixels.len() == width * height,
        "{} pixels for a {width}x{height} image",
        pixels.len()
    );
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header()?;
    let bytes: Vec<u8> = pixels.iter().flatten().copied().collect();
    writer.write_image_data(&bytes)?;
    Ok(())
}
