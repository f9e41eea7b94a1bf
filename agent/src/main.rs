//! `aos-agent`: the onboard agent's command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use proto::wire::{MissionKey, Sealer};
use proto::{Direction, DroneId};
use std::io::Write;

#[derive(Parser)]
#[command(name = "aos-agent", version, about = "aos-sar onboard agent: find people under forest canopy")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print a fresh random 256-bit mission key (64 hex digits) for the agent and the ground.
    Keygen,
    /// Print the sealed downlink packets of a scripted detection (first sighting, thumbnail,
    /// status, confirming re-sample, evidence), one hex packet per line, e.g. to feed
    /// `aos-ground inspect`.
    Packets {
        /// Mission key, 64 hex digits (see `keygen`).
        #[arg(long, env = "AOS_MISSION_KEY", hide_env_values = true)]
        key: String,
        /// This drone's id within the mission.
        #[arg(long, default_value_t = 1)]
        drone: u16,
        /// First sequence number to use (must exceed every number used before with this key).
        #[arg(long, default_value_t = 1)]
        seq: u32,
    },
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        // A closed pipe (`| head`) is the reader's choice, not an error.
        Err(e) if e.downcast_ref::<std::io::Error>().is_some_and(|e| e.kind() == std::io::ErrorKind::BrokenPipe) => {
            std::process::ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Keygen => {
            let key: [u8; 32] = rand::random();
            println!("{}", MissionKey::from_bytes(key).to_hex());
        }
        Command::Packets { key, drone, seq } => {
            let key = MissionKey::from_hex(&key).map_err(anyhow::Error::msg).context("--key")?;
            let mut sealer = Sealer::new(&key, DroneId(drone), Direction::Downlink, seq);
            let packets = agent::report::seal_all(&mut sealer, &agent::report::scripted_detection()?)?;
            let mut out = std::io::stdout().lock();
            for p in &packets {
                writeln!(out, "{}", hex::encode(&p.bytes))?;
            }
            tracing::info!(packets = packets.len(), next_seq = sealer.next_seq(), "sealed");
        }
    }
    Ok(())
}
