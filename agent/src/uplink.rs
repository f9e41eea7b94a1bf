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

/// What orders wait on the link, as far as the flight loop must know at once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Waiting {
    Nothing,
    /// Priors or commands that need not break off a scan.
    Orders,
    /// A pause or a return home: the operator wants the drone to stop what it does now.
    Urgent,
}

impl Waiting {
    pub fn of(orders: &[Order]) -> Waiting {
        let urgent = |o: &Order| matches!(o, Order::Command(MissionCommand::Pause | MissionCommand::ReturnHome));
        match orders {
            [] => Waiting::Nothing,
            _ if orders.iter().any(urgent) => Waiting::Urgent,
            _ => Waiting::Orders,
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pause_or_a_return_home_is_urgent_among_any_orders() {
        let grid = proto::GridSpec::new(0.0, 0.0, 30.0, 1, 2).unwrap();
        let priors = Order::Priors(CellPriors::uniform(grid));
        let c = |c: MissionCommand| Order::Command(c);
        assert_eq!(Waiting::of(&[]), Waiting::Nothing);
        assert_eq!(Waiting::of(&[priors.clone(), c(MissionCommand::Resume)]), Waiting::Orders);
        assert_eq!(Waiting::of(&[priors.clone(), c(MissionCommand::Pause)]), Waiting::Urgent);
        assert_eq!(Waiting::of(&[c(MissionCommand::ReturnHome), priors]), Waiting::Urgent);
        assert!(Waiting::Urgent > Waiting::Orders && Waiting::Orders > Waiting::Nothing, "the order breaks use");
    }
}
