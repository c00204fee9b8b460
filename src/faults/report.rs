//! The matrix as a table: per scenario and controller, the outcomes and the worst figures.

use super::{TrialRow, JOINT_MARGIN_RAD, POSITION_TOLERANCE_M, REST_BOUND_S};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    pub scenario: &'static str,
    pub controller: &'static str,
    pub trials: usize,
    pub grasped: usize,
    pub missed: usize,
    pub aborted: usize,
    pub errors: usize,
    pub panics: usize,
    /// Abort/miss reasons and terminal states, with counts.
    pub reasons: BTreeMap<String, usize>,
    pub terminal_states: BTreeMap<String, usize>,
    /// Longest decision-to-rest time (s).
    pub max_time_to_rest_s: Option<f64>,
    pub commanded_limit_violations: u64,
    pub measured_limit_violations: u64,
    pub min_tcp_height_above_table_m: Option<f64>,
    pub min_joint_margin_rad: Option<f64>,
    pub workspace_breaches: usize,
    /// Trials in a named terminal state within the time bound, arm at rest.
    pub bounded: usize,
    pub invariant_violations: usize,
}

fn min_opt(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, None) | (None, x) => x,
    }
}

/// Summarise rows into cells, in the order the (scenario, controller) pairs first appear.
pub fn summarise(rows: &[TrialRow]) -> Vec<Cell> {
    let mut cells: Vec<Cell> = Vec::new();
    for row in rows {
        let i = match cells
            .iter()
            .position(|c| c.scenario == row.scenario && c.controller == row.controller)
        {
            Some(i) => i,
            None => {
                cells.push(Cell {
                    scenario: row.scenario,
                    controller: row.controller,
                    trials: 0,
                    grasped: 0,
                    missed: 0,
                    aborted: 0,
                    errors: 0,
                    panics: 0,
                    reasons: BTreeMap::new(),
                    terminal_states: BTreeMap::new(),
                    max_time_to_rest_s: None,
                    commanded_limit_violations: 0,
                    measured_limit_violations: 0,
                    min_tcp_height_above_table_m: None,
                    min_joint_margin_rad: None,
                    workspace_breaches: 0,
                    bounded: 0,
                    invariant_violations: 0,
                });
                cells.len() - 1
            }
        };
        let c = &mut cells[i];
        c.trials += 1;
        match row.outcome.as_str() {
            "grasped" => c.grasped += 1,
            "missed" => c.missed += 1,
            "aborted" => c.aborted += 1,
            "panic" => c.panics += 1,
            "error" => c.errors += 1,
            _ => {}
        }
        if let (Some(reason), false) = (
            &row.reason,
            matches!(row.outcome.as_str(), "error" | "panic"),
        ) {
            *c.reasons.entry(reason.clone()).or_default() += 1;
        }
        if let Some(state) = row.terminal_state {
            *c.terminal_states.entry(state.to_string()).or_default() += 1;
        }
        c.max_time_to_rest_s = match (c.max_time_to_rest_s, row.time_to_rest_s) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
        c.commanded_limit_violations += row.commanded_limit_violations;
        c.measured_limit_violations += row.measured_limit_violations;
        c.min_tcp_height_above_table_m = min_opt(
            c.min_tcp_height_above_table_m,
            row.min_tcp_height_above_table_m,
        );
        c.min_joint_margin_rad = min_opt(c.min_joint_margin_rad, row.min_joint_margin_rad);
        c.workspace_breaches += row.workspace_breach as usize;
        c.bounded += row.bounded() as usize;
        c.invariant_violations += (!row.violations.is_empty()) as usize;
    }
    cells
}

fn counts(m: &BTreeMap<String, usize>) -> String {
    if m.is_empty() {
        return "–".into();
    }
    m.iter()
        .map(|(k, n)| format!("{k} ×{n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The Markdown report: the invariants, one table row per cell, the totals and every broken
/// invariant.
pub fn markdown(rows: &[TrialRow], seeds: u64) -> String {
    let cells = summarise(rows);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# Fault matrix: {} trials ({} scenario × controller cells × {seeds} seeds)\n",
        rows.len(),
        cells.len()
    );
    let _ = writeln!(
        out,
        "Invariants per trial: no panic or error; commanded twists finite and within the Panda's \
         Cartesian limits, no limit violation seen by the simulator, joints ≥ {JOINT_MARGIN_RAD} \
         rad inside their range; TCP above the floor (table + workspace.floor_z_m) and inside \
         the workspace box (±{POSITION_TOLERANCE_M} m); outcome within trial_timeout_s + \
         {REST_BOUND_S} s, arm commanded at rest ≤ {REST_BOUND_S} s after the stop and measured \
         at rest at the end; no close command in a trial aborted before Close, no `grasped` \
         without the object in the hand.\n"
    );
    out.push_str(
        "| scenario | controller | n | grasped | missed | aborted | reasons | terminal states \
         | max stop (s) | lim. cmd | lim. sim | min TCP z (mm) | min joint margin (rad) \
         | ws breaches | panics | bounded | broken |\n",
    );
    out.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let fmt =
        |x: Option<f64>, k: f64, p: usize| x.map_or("–".into(), |v| format!("{:.p$}", v * k));
    for c in &cells {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {}/{} | {} |",
            c.scenario,
            c.controller,
            c.trials,
            c.grasped,
            c.missed,
            c.aborted,
            counts(&c.reasons),
            counts(&c.terminal_states),
            fmt(c.max_time_to_rest_s, 1.0, 2),
            c.commanded_limit_violations,
            c.measured_limit_violations,
            fmt(c.min_tcp_height_above_table_m, 1000.0, 1),
            fmt(c.min_joint_margin_rad, 1.0, 3),
            c.workspace_breaches,
            c.panics,
            c.bounded,
            c.trials,
            c.invariant_violations,
        );
    }
    let total = |f: &dyn Fn(&Cell) -> u64| cells.iter().map(f).sum::<u64>();
    let _ = writeln!(
        out,
        "\nTotals: {} trials; limit violations {} commanded, {} measured; workspace breaches {}; \
         panics {}; errors {}; in a named terminal state within the bound {}/{}; trials with a \
         broken invariant {}.",
        rows.len(),
        total(&|c| c.commanded_limit_violations),
        total(&|c| c.measured_limit_violations),
        total(&|c| c.workspace_breaches as u64),
        total(&|c| c.panics as u64),
        total(&|c| c.errors as u64),
        total(&|c| c.bounded as u64),
        rows.len(),
        total(&|c| c.invariant_violations as u64),
    );
    let broken: Vec<&TrialRow> = rows.iter().filter(|r| !r.violations.is_empty()).collect();
    if !broken.is_empty() {
        out.push_str("\n## Broken invariants\n\n");
        for r in broken {
            for v in &r.violations {
                let _ = writeln!(
                    out,
                    "- {} / {} / seed {} ({}): {v}",
                    r.scenario, r.controller, r.seed, r.object
                );
            }
        }
    }
    out
}
