//! `truscal export`: a calibration.json to a ROS 2 launch file, 3D Slicer transform files, a
//! PLUS CoordinateDefinitions fragment, or JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use truscal_pipeline::export::{export, ExportFormat};

/// The formats of `--to`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Format {
    /// ROS 2 launch file (XML) of static_transform_publishers (m); --out is the file.
    Ros2,
    /// ITK .tfm files as 3D Slicer loads them (LPS resampling transforms, mm); --out is a folder.
    Slicer,
    /// PLUS CoordinateDefinitions XML fragment (ImageToProbe, pixels to mm); --out is the file.
    Plus,
    /// The calibration/1 JSON document; --out is the file.
    Json,
}

/// Options of `truscal export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The calibration.json to export.
    pub calibration: PathBuf,
    /// The format.
    #[arg(long = "to", value_enum)]
    pub to: Format,
    /// Output file (ros2, plus, json) or folder (slicer).
    #[arg(long)]
    pub out: PathBuf,
    /// MAP.toml with the frame ids (left.frame_id, planes.S.frame_id, ...) for ros2.
    #[arg(long)]
    pub map: Option<PathBuf>,
}

/// Runs `truscal export`.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let format = match args.to {
        Format::Ros2 => ExportFormat::Ros2,
        Format::Slicer => ExportFormat::Slicer,
        Format::Plus => ExportFormat::Plus,
        Format::Json => ExportFormat::Json,
    };
    let files = export(&args.calibration, format, &args.out, args.map.as_deref())?;
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(ExitCode::SUCCESS)
}
