//! The operator's orders from the ground (priors, commands), as the flight loop obeys them.

use crate::mission::{Applied, Search};
use proto::{CellPriors, MissionCommand};

/// What the operator sent up, as the transport delivers it (committed, in order).
#[derive(Debug, Clone, PartialEq)]
pub enum Order {
    /// A complete priors revision, newer than any before.
    Priors(CellPriors),
    Command(MissionCommand),
}

/// Applies one order to the search and says what the flight loop must do about it.
pub fn obey(search: &mut Search, order: &Order) -> Applied {
    match order {
        Order::Priors(p) => match search.accept_priors(p) {
            Ok(()) => {
                tracing::info!("operator priors revision {} applied", p.revision);
                Applied::Done
            }
            Err(e) => {
                tracing::warn!("operator priors revision {} not applied: {e}", p.revision);
                Applied::Refused("priors for another grid")
            }
        },
        Order::Command(c) => {
            let a = search.apply_command(c);
            match a {
                Applied::Refused(why) => tracing::warn!("operator command {c:?} refused: {why}"),
                _ => tracing::info!("operator command {c:?}: {a:?}"),
            }
            a
        }
    }
}
