//! What the gate can see: the exact power of each reference cell's paired test against a
//! drop of [`GATE_DROP`], at the Holm level the cell gets when it is the only one that drops
//! (`alpha / m`, the hardest case) and at `alpha` itself, under both outcome models of
//! [`super::exact::OutcomeModel`]. Written into the reference header and printed by
//! `segbench regress --explain`.

use super::exact::{paired_power, OutcomeModel};
use super::reference::CellCount;

/// The drop, in success-rate points (as a fraction), the gate is sized to catch.
pub const GATE_DROP: f64 = 0.15;
/// The power the gate is sized for.
pub const TARGET_POWER: f64 = 0.8;

/// The power of one cell.
#[derive(Debug, Clone, PartialEq)]
pub struct CellPower {
    /// `task / variant` (with demos and seed when not the only ones).
    pub label: String,
    /// Paired episodes.
    pub episodes: usize,
    /// Reference success rate.
    pub p0: f64,
    /// `None` when the reference rate is below [`GATE_DROP`] (such a drop cannot happen).
    pub power: Option<PowerAt>,
}

/// Powers of one cell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerAt {
    /// Independent outcomes, at Holm's first level `alpha / m`.
    pub independent_alone: f64,
    /// Pure flips, at `alpha / m`.
    pub flips_alone: f64,
    /// Independent outcomes, at `alpha` (the last Holm level: when every other cell drops
    /// too).
    pub independent_at_alpha: f64,
}

/// The power of every cell of `cells` (the reference's) at family-wise level `alpha`.
pub fn gate_power(cells: &[CellCount], alpha: f64) -> Vec<CellPower> {
    let m = cells.len().max(1);
    let level = alpha / m as f64;
    cells
        .iter()
        .map(|c| {
            let p0 = c.rate();
            let p1 = p0 - GATE_DROP;
            let n = c.episodes;
            let power = (p1 >= 0.0).then(|| PowerAt {
                independent_alone: paired_power(n, p0, p1, level, OutcomeModel::Independent),
                flips_alone: paired_power(n, p0, p1, level, OutcomeModel::PureFlips),
                independent_at_alpha: paired_power(n, p0, p1, alpha, OutcomeModel::Independent),
            });
            CellPower {
                label: format!(
                    "{} / {} / {} demos / seed {}",
                    c.id.task, c.id.variant, c.id.n_demos, c.id.seed
                ),
                episodes: n,
                p0,
                power,
            }
        })
        .collect()
}

/// The gate's rule and each cell's power, as lines (each starts with `- `, so none reads as
/// a `key: value` header line).
pub fn explain_lines(cells: &[CellCount], alpha: f64) -> Vec<String> {
    let m = cells.len();
    // 1 - 0.95 is 0.05000000000000004 in floating point; print what the user typed.
    let shown = (alpha * 1e9).round() / 1e9;
    let mut lines = vec![
        format!(
            "- rule: per cell, the exact one-sided paired test on episodes with the same env \
             seed (McNemar, P(Bin(lost + gained, 1/2) >= lost)); Holm's step-down rule over \
             all {m} cells at family-wise false-alarm rate {shown} (a cell alone is tested at \
             {:.4}, the last at {shown}); a DROP fails",
            alpha / m.max(1) as f64
        ),
        format!(
            "- power to catch a {:.0}-point drop (exact; independent outcomes = the new \
             policy's episodes independent of the reference's, the conservative case; pure \
             flips = only successes turn into failures); target {:.0}%:",
            100.0 * GATE_DROP,
            100.0 * TARGET_POWER
        ),
    ];
    for c in gate_power(cells, alpha) {
        let head = format!(
            "-   {}: {} episodes at {:.1}%",
            c.label,
            c.episodes,
            100.0 * c.p0
        );
        lines.push(match c.power {
            Some(p) => format!(
                "{head} -> {:.1}%: {:.2} alone (independent), {:.2} alone (pure flips), {:.2} \
                 at {shown} (independent){}",
                100.0 * (c.p0 - GATE_DROP),
                p.independent_alone,
                p.flips_alone,
                p.independent_at_alpha,
                if p.independent_alone >= TARGET_POWER {
                    ""
                } else {
                    " [below target when alone]"
                }
            ),
            None => format!(
                "{head}: below {:.0}%, a {:.0}-point drop cannot happen (checks only collapse \
                 to 0 and improvements)",
                100.0 * GATE_DROP,
                100.0 * GATE_DROP
            ),
        });
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::regress::reference::tests::cell;

    #[test]
    fn power_lines_for_a_gate() {
        let cells = vec![
            cell("package-v0", "SegDiff", 110, 200),
            cell("package-v0", "RAND", 10, 200),
        ];
        let p = gate_power(&cells, 0.05);
        let a = p[0].power.unwrap();
        assert!(a.independent_alone < a.independent_at_alpha);
        assert!(a.independent_alone < a.flips_alone);
        assert!(p[1].power.is_none());
        let lines = explain_lines(&cells, 0.05);
        assert!(lines[0].contains("all 2 cells") && lines[0].contains("0.0250"));
        assert!(
            lines[2].contains("200 episodes at 55.0% -> 40.0%"),
            "{}",
            lines[2]
        );
        assert!(lines[3].contains("cannot happen"), "{}", lines[3]);
        assert!(lines.iter().all(|l| l.starts_with("- ")));
    }
}
