//! Patch correlation surfaces stacked over the frames of a trip (seed 001 §3.4.2 end, §3.6).
//!
//! Both cameras are fixed on the rig, so after the pre-alignment the residual displacement at
//! each place of the thermal frame is the same in every frame of a trip. Instead of demanding a
//! clear peak from every frame's patch, the correlation sums of each patch (at the pyramid's
//! coarsest level, around the pre-alignment) are added over the frames — the ZNCC of the patch
//! stacked over time — and each place yields one direction-weighted correspondence from the
//! peak of its stacked surface. Frames without structure add (almost) nothing; faint but
//! consistent structure (a hazy horizon, a faint wave pattern) adds up over the trip.
//!
//! A stack also keeps the first frames' coarsest levels (a few hundred kB each), so that once a
//! first estimate exists the surfaces can be stacked again around it ([`SurfaceStack::constraints_at`]):
//! the peaks are then measured near zero shift, where the quadratic peak fit is least biased,
//! as the coarse-to-fine passes of [`crate::align::patches::patch_align`] do for one pair.

use crate::align::constraint_fit::Constraint;
use crate::align::homography::Homography;
use crate::align::motion_model::Point;
use crate::align::patch_options::PatchOptions;
use crate::align::patch_surface::{patch_surfaces, peak_constraint, Level, PatchSurface};
use crate::align::patches::{coarsest_factor, make_level, to_level};
use crate::align::raster::Plane;
use crate::error::{Error, Result};
use std::collections::BTreeMap;

/// Frames whose levels a stack keeps for re-stacking by default.
pub const DEFAULT_KEPT_FRAMES: usize = 64;

/// Stacked patch surfaces of a trip (module doc).
#[derive(Debug)]
pub struct SurfaceStack {
    factor: f64,
    size: Option<(usize, usize)>,
    b: usize,
    cells: BTreeMap<(usize, usize), PatchSurface>,
    observations: usize,
    kept: Vec<Level>,
    max_kept: usize,
}

impl Default for SurfaceStack {
    fn default() -> Self {
        Self::with_kept_frames(DEFAULT_KEPT_FRAMES)
    }
}

/// Adds `surfaces` into `cells` (the stacked sums per patch place).
fn accumulate(cells: &mut BTreeMap<(usize, usize), PatchSurface>, surfaces: Vec<PatchSurface>) {
    for sf in surfaces {
        let e = cells.entry((sf.x0, sf.y0)).or_insert_with(|| PatchSurface {
            num: vec![0.0; sf.num.len()],
            et: vec![0.0; sf.et.len()],
            em: 0.0,
            ..sf.clone()
        });
        for k in 0..sf.num.len() {
            if sf.num[k].is_finite() {
                e.num[k] += sf.num[k];
                e.et[k] += sf.et[k];
            }
        }
        e.em += sf.em;
    }
}

impl SurfaceStack {
    /// An empty stack that keeps [`DEFAULT_KEPT_FRAMES`] frames for re-stacking.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty stack that keeps up to `max_kept` frames for re-stacking (0: none; then
    /// [`Self::constraints_at`] finds nothing).
    pub fn with_kept_frames(max_kept: usize) -> Self {
        SurfaceStack {
            factor: 1.0,
            size: None,
            b: 0,
            cells: BTreeMap::new(),
            observations: 0,
            kept: Vec::new(),
            max_kept,
        }
    }

    /// Adds one pair (thermal grey, pre-aligned RGB grey and its validity, thermal frame);
    /// returns how many patch surfaces it contributed. Errors on a size change.
    pub fn add(
        &mut self,
        thermal: &Plane,
        rgb: &Plane,
        valid: &Plane,
        o: &PatchOptions,
    ) -> Result<usize> {
        let (w, h) = (thermal.width, thermal.height);
        if (rgb.width, rgb.height) != (w, h) || (valid.width, valid.height) != (w, h) {
            return Err(Error::Shape(format!(
                "patch stack: thermal {w}x{h}, rgb {}x{}, mask {}x{} differ",
                rgb.width, rgb.height, valid.width, valid.height
            )));
        }
        if let Some(sz) = self.size {
            if sz != (w, h) {
                return Err(Error::Shape(format!(
                    "patch stack: frame {w}x{h} after {}x{} frames",
                    sz.0, sz.1
                )));
            }
        }
        let f = coarsest_factor(w, h, o);
        let lev = make_level(thermal, rgb, valid, f, o);
        let Some((side, surfaces)) =
            patch_surfaces(&lev, &Homography::identity(), o.search_radius, o)
        else {
            return Ok(0);
        };
        self.size = Some((w, h));
        self.factor = f;
        self.b = side.b;
        let n = surfaces.len();
        accumulate(&mut self.cells, surfaces);
        self.observations += n;
        if n > 0 && self.kept.len() < self.max_kept {
            self.kept.push(lev);
        }
        Ok(n)
    }

    /// Patch observations added so far (patches × frames).
    pub fn observations(&self) -> usize {
        self.observations
    }

    /// Thermal-frame centres of the places observed so far (level-0 pixels).
    pub fn centres(&self) -> Vec<Point> {
        let c = (self.b as f64 - 1.0) / 2.0;
        self.cells
            .keys()
            .map(|&(x, y)| ((x as f64 + c) * self.factor, (y as f64 + c) * self.factor))
            .collect()
    }

    /// One correspondence per place whose stacked surface has a clear peak (level-0 pixels,
    /// pre-aligned RGB → thermal), around the pre-alignment.
    pub fn constraints(&self, o: &PatchOptions) -> Vec<Constraint> {
        self.peaks(&self.cells, o.search_radius, &Homography::identity(), o)
    }

    /// The kept frames stacked again with the RGB side warped by `h` (level-0 pixels,
    /// pre-aligned RGB → thermal) and searched within `o.refine_radius`: one correspondence
    /// per place with a clear stacked peak, measured near zero shift if `h` is close.
    pub fn constraints_at(&self, h: &Homography, o: &PatchOptions) -> Vec<Constraint> {
        let hl = to_level(h, self.factor);
        let mut cells = BTreeMap::new();
        let mut hinv = None;
        for lev in &self.kept {
            if let Some((side, surfaces)) = patch_surfaces(lev, &hl, o.refine_radius, o) {
                hinv = Some(side.hinv);
                accumulate(&mut cells, surfaces);
            }
        }
        match hinv {
            Some(hinv) => self.peaks(&cells, o.refine_radius, &hinv, o),
            None => Vec::new(),
        }
    }

    /// Peak constraints of stacked `cells` searched within `radius`, `hinv` mapping thermal to
    /// pre-aligned RGB (level pixels), scaled to level-0 pixels.
    fn peaks(
        &self,
        cells: &BTreeMap<(usize, usize), PatchSurface>,
        radius: usize,
        hinv: &Homography,
        o: &PatchOptions,
    ) -> Vec<Constraint> {
        let f = self.factor;
        let o = PatchOptions {
            min_score: o.stack_min_score,
            ..*o
        };
        cells
            .values()
            .filter_map(|sf| peak_constraint(sf, radius, self.b, hinv, &o))
            .map(|c| Constraint {
                src: (c.src.0 * f, c.src.1 * f),
                dst: (c.dst.0 * f, c.dst.1 * f),
                ..c
            })
            .collect()
    }
}
