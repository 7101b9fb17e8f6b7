//! `particled param`: set parameters (all at one step boundary) or read them.

use super::{emit, ACKNOWLEDGED};
use clap::Subcommand;
use particled::client::{
    outcome_line, parse_assignment, value_text, Client, ClientError, ConnectArgs,
};
use particled::protocol::{ParamCmd, WireValue};
use std::collections::BTreeMap;

#[derive(clap::Args)]
#[command(after_help = ACKNOWLEDGED)]
pub struct ParamArgs {
    #[command(subcommand)]
    pub op: ParamOp,
    #[command(flatten)]
    pub conn: ConnectArgs,
}

#[derive(Subcommand)]
pub enum ParamOp {
    /// Set parameters, all together at one step boundary, or none if one is rejected.
    ///
    /// VALUE is read as: true/false a bool; an integer an int; a number a float; [x,y,z] or
    /// x,y,z a vector; anything else a string.
    Set {
        #[arg(value_name = "NAME=VALUE", required = true, value_parser = parse_assignment)]
        values: Vec<(String, WireValue)>,
    },
    /// Print current values as NAME = VALUE: the named parameters, or every one.
    Get { names: Vec<String> },
}

/// Rejects `param set a=1 a=2` as a usage error (status 2), before connecting.
pub fn check_distinct(values: &[(String, WireValue)]) {
    let mut seen = std::collections::BTreeSet::new();
    for (name, _) in values {
        if !seen.insert(name) {
            eprintln!("error: parameter '{name}' is given twice");
            std::process::exit(2);
        }
    }
}

/// Sets parameters and prints when they took effect, or prints current values.
pub async fn param(client: &Client, op: ParamOp) -> Result<(), ClientError> {
    match op {
        ParamOp::Set { values } => {
            let values: BTreeMap<String, WireValue> = values.into_iter().collect();
            let event = client.param(&ParamCmd::Set { values }).await?;
            emit(&outcome_line(&event));
            // The scene says the integrator chosen cannot hold it at this step.
            let warning = event.detail.as_ref().and_then(|d| d.get("warning"));
            if let Some(warning) = warning.and_then(|w| w.as_str()) {
                eprintln!("warning: {warning}");
            }
        }
        ParamOp::Get { names } => {
            let names = (!names.is_empty()).then_some(names);
            let values = client.param_get(names.as_deref()).await?;
            let width = values.keys().map(|n| n.len()).max().unwrap_or(0);
            for (name, value) in &values {
                if !emit(&format!("{name:<width$} = {}", value_text(value))) {
                    break;
                }
            }
        }
    }
    Ok(())
}
