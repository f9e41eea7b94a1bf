//! Planner decision time: one Eq. 1 + Eq. 2 choice of the next cell, and the direction to scan
//! it in, over 10,000 cells
//! (100 x 100 cells of 30 m, 9 km²) with smooth random priors, and the same with a uniform grid
//! where Eq. 1 ties are common; the paper's on-board planner took 1 ms.
//!
//! `scripts/bench.sh plan`

mod common;
use common::median_ms;

use agent::plan::{Mode, Planner};
use proto::grid::{CellPriors, GridSpec};

fn main() {
    let grid = GridSpec::new(0.0, 0.0, 30.0, 100, 100).expect("grid");
    let smooth: Vec<f32> = (0..10_000)
        .map(|i| {
            let (r, c) = ((i / 100) as f32, (i % 100) as f32);
            1.0 + (r / 9.0).sin() * (c / 13.0).cos() + 0.1 * ((i * 7919) % 13) as f32
        })
        .collect();
    println!("planner decision over 10,000 cells (medians of 201)");
    for (name, priors) in [
        ("smooth priors", CellPriors::new(grid, 1, smooth).expect("priors")),
        ("uniform priors", CellPriors::uniform(grid)),
    ] {
        for mode in [Mode::Adaptive, Mode::Bayesian] {
            let mut p = Planner::new(&priors, mode, 0.8);
            // Half the grid scanned first, so the decision is taken mid-mission.
            let mut at = [1500.0, 1500.0];
            for _ in 0..50 {
                let a = p.next_scan(at).expect("cells left");
                p.record_scan(a.cell.expect("cell"), None);
                at = a.end;
            }
            // Adaptive and Bayesian choices do not change the planner: no clone needed.
            let cell_us = 1e3
                * median_ms(
                    || {
                        std::hint::black_box(p.next_cell(at));
                    },
                    201,
                );
            let us = 1e3
                * median_ms(
                    || {
                        std::hint::black_box(p.next_scan(at));
                    },
                    201,
                );
            println!(
                "  {name}, {mode:?}: {us:.0} us per decision (the cell alone {cell_us:.0} us, then its scan direction)"
            );
        }
    }
}
