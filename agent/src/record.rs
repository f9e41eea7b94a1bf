//! A recording of the mission for the rerun viewer (cargo feature `rerun`): after every aperture
//! its centre frame, the integral with its detections, the search grid with each cell's
//! probability and whether it was scanned, the path flown, and the candidates by state, on a
//! `mission` timeline of mission seconds. Written to an `.rrd` file (`aos-agent demo --record`);
//! open it with `rerun FILE.rrd` (PyPI `rerun-sdk==0.36.3` ships the viewer).
//!
//! Without the feature [`Recorder::to_file`] says how to get it and nothing is recorded.

use crate::integrate::Integral;
use crate::mission::Search;
use crate::preprocess::Frame;
use anyhow::Result;
use std::path::Path;

/// Where the mission is recorded (cheap to clone: a handle to one recording).
#[derive(Clone)]
pub struct Recorder {
    #[cfg(feature = "rerun")]
    rec: rerun::RecordingStream,
    #[cfg(not(feature = "rerun"))]
    never: std::convert::Infallible,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Recorder")
    }
}

/// One aperture as recorded.
#[derive(Debug)]
pub struct Aperture<'a> {
    pub index: usize,
    pub time_s: f64,
    pub centre_frame: Option<&'a Frame>,
    pub integral: Option<&'a Integral>,
    /// The detector's boxes in integral pixels.
    pub boxes: &'a [crate::detect::Detection],
    pub path: &'a [[f64; 3]],
}

#[cfg(feature = "rerun")]
impl Recorder {
    /// A recording into `path` (`.rrd`), created now.
    pub fn to_file(path: &Path) -> Result<Recorder> {
        let rec = rerun::RecordingStreamBuilder::new("aos-sar")
            .save(path)
            .map_err(|e| anyhow::anyhow!("cannot record to {}: {e}", path.display()))?;
        Ok(Recorder { rec })
    }

    /// Records one aperture and the state of the search after it.
    pub fn aperture(&self, a: &Aperture<'_>, search: &Search) -> Result<()> {
        let rec = &self.rec;
        rec.set_duration_secs("mission", a.time_s);
        rec.set_time_sequence("aperture", a.index as i64);
        if let Some(f) = a.centre_frame {
            rec.log("drone/camera", &rerun::Image::from_l8(to_u8(&f.data), [f.size, f.size]))?;
        }
        if let Some(img) = a.integral {
            let n = img.normalised();
            let bytes: Vec<u8> = n.iter().map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8).collect();
            rec.log("drone/integral", &rerun::Image::from_l8(bytes, [img.size, img.size]))?;
            let boxes = rerun::Boxes2D::from_mins_and_sizes(
                a.boxes.iter().map(|b| (b.x, b.y)),
                a.boxes.iter().map(|b| (b.w, b.h)),
            )
            .with_labels(a.boxes.iter().map(|b| format!("{:.0} %", b.confidence * 100.0)))
            .with_colors(
                a.boxes.iter().map(|b| if b.confidence >= 0.10 { [0, 200, 0, 255] } else { [255, 176, 0, 255] }),
            );
            rec.log("drone/integral/detections", &boxes)?;
        }
        // The grid: each cell filled by its probability relative to the largest, scanned ones grey.
        let grid = &search.planner.grid;
        let top = search.planner.p.iter().copied().fold(0.0f64, f64::max).max(f64::MIN_POSITIVE);
        let cells: Vec<_> = grid.cells().filter_map(|c| grid.center(c).map(|e| (c, e))).collect();
        let half = (grid.cell_size / 2.0) as f32;
        let colours: Vec<[u8; 4]> = cells
            .iter()
            .map(|(c, _)| {
                let i = usize::from(c.0);
                if search.planner.scanned.get(i).is_some_and(|n| *n > 0) {
                    [128, 128, 128, 160]
                } else {
                    let t = (search.planner.p.get(i).copied().unwrap_or(0.0) / top).clamp(0.0, 1.0);
                    [255 - (55.0 * t) as u8, (230.0 * (1.0 - t)) as u8, 0, 60 + (140.0 * t) as u8]
                }
            })
            .collect();
        rec.log(
            "map/cells",
            &rerun::Boxes3D::from_centers_and_half_sizes(
                cells.iter().map(|(_, e)| (e.e as f32, e.n as f32, 0.0)),
                cells.iter().map(|_| (half, half, 0.0)),
            )
            .with_colors(colours)
            .with_fill_mode(rerun::FillMode::Solid),
        )?;
        let path: Vec<[f32; 3]> = a.path.iter().map(|p| [p[0] as f32, p[1] as f32, p[2] as f32]).collect();
        rec.log("map/path", &rerun::LineStrips3D::new([path]).with_colors([[0, 80, 208, 255]]))?;
        let cands = &search.candidates;
        rec.log(
            "map/candidates",
            &rerun::Points3D::new(
                cands.iter().map(|c| (c.position[0] as f32, c.position[1] as f32, c.position[2] as f32)),
            )
            .with_radii(cands.iter().map(|_| 1.5f32))
            .with_colors(cands.iter().map(|c| match c.state {
                proto::wire::Verdict::Confirmed => [224, 0, 0, 255],
                proto::wire::Verdict::Rejected => [144, 144, 144, 255],
                _ => [255, 176, 0, 255],
            }))
            .with_labels(cands.iter().map(|c| format!("#{} {:.0} %", c.id.0, c.last_confidence() * 100.0))),
        )?;
        Ok(())
    }

    /// Writes what is buffered to the file.
    pub fn flush(&self) -> Result<()> {
        self.rec.flush_blocking().map_err(|e| anyhow::anyhow!("recording: {e}"))
    }
}

#[cfg(not(feature = "rerun"))]
impl Recorder {
    pub fn to_file(path: &Path) -> Result<Recorder> {
        anyhow::bail!(
            "cannot record to {}: this aos-agent was built without rerun; build it with `cargo build --release -p aos-agent --features rerun`",
            path.display()
        )
    }

    pub fn aperture(&self, _: &Aperture<'_>, _: &Search) -> Result<()> {
        match self.never {}
    }

    pub fn flush(&self) -> Result<()> {
        match self.never {}
    }
}

/// A frame in kelvin or counts as 8 bits, stretched between its 1st and 99th percentiles.
#[cfg(feature = "rerun")]
fn to_u8(v: &[f32]) -> Vec<u8> {
    let mut s: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return vec![0; v.len()];
    }
    s.sort_by(f32::total_cmp);
    let (lo, hi) = (s[s.len() / 100], s[s.len() * 99 / 100]);
    let span = (hi - lo).max(f32::EPSILON);
    v.iter().map(|x| (((x - lo) / span).clamp(0.0, 1.0) * 255.0).round() as u8).collect()
}
