//! report.md: the same tables as the HTML in Markdown, with the figures as files under
//! `assets/<model>/` (the HTML embeds them instead).

use super::{card_facts, fmt_f, fmt_ms, html::anchor, opt_ms, paper, scope, ModelReport, Report};
use crate::fidelity::MeanStd;
use std::fmt::Write;

/// Table cells must not contain `|` or newlines.
fn cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The asset folder of a model (its id made file-name safe).
fn folder(m: &ModelReport) -> String {
    format!("assets/{}", anchor(&m.id).trim_start_matches("model-"))
}

/// The figure files report.md links to: (path relative to the report folder, bytes).
pub fn assets(r: &Report) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for m in &r.models {
        let dir = folder(m);
        let f = &m.figures;
        for (name, svg) in [
            ("tau.svg", &f.tau_svg),
            ("curves.svg", &f.curves_svg),
            ("pruning.svg", &f.pruning_svg),
            ("drift.svg", &f.drift_svg),
        ] {
            if let Some(svg) = svg {
                out.push((format!("{dir}/{name}"), svg.clone().into_bytes()));
            }
        }
        for p in &f.prototypes {
            if let Some(png) = &p.state_png {
                out.push((format!("{dir}/prototype-{}.png", p.index), png.clone()));
            }
            if let Some(svg) = &p.gaussian_svg {
                out.push((format!("{dir}/prototype-{}-gaussian.svg", p.index), svg.clone().into_bytes()));
            }
        }
    }
    out
}

/// Renders the report as Markdown.
pub fn render(r: &Report) -> String {
    let mut s = String::new();
    let o = &r.options;
    let _ = writeln!(s, "# {}\n", o.title);
    let _ = writeln!(
        s,
        "{}. Every number is in `report.json`; `docs/report.md` says how each is computed.\n",
        scope(r)
    );
    for sk in &r.skipped {
        let _ = writeln!(s, "- skipped {}: {}", sk.path, sk.error);
    }
    s.push_str("## Comparison across models (paper Tables 2–3)\n\n");
    s.push_str("| Env | Algo | Models (seed) | Steps | Return, across seeds | Return, all episodes | Paper return (Table 2) | Fidelity, across seeds | Fidelity, all states | Paper fidelity (Table 3) | Deletion AUC (random) | Insertion AUC (random) | Gap top-1 − bottom-1 | Kept for 95% | Paper (Fig. 5) | Randomisation passed |\n");
    s.push_str("|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|\n");
    for c in &r.comparison {
        let models: Vec<String> =
            c.models.iter().zip(&c.seeds).map(|(m, sd)| format!("{} ({sd})", cell(m))).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} |",
            cell(&c.env),
            cell(c.algo.as_str()),
            models.join(", "),
            c.steps_cell(),
            c.value_cells().join(" | "),
        );
    }
    s.push_str("\nAcross seeds: mean ± std (population) over the group's models of each model's mean. All episodes / all states: pooled over every episode or visited state of the group (for one model, its own mean ± std as in the paper's tables). Kept for 95%: smallest number of prototypes kept (least important removed first: smallest τ, or ‖W·i‖₂) with return ≥ R₀ − 0.05·|R₀|.\n");
    if !r.paper.is_empty() {
        s.push_str("\n### The paper's values\n\n| Env | SAC | Shared-PW-Net | ProtoSAC | Fidelity Shared-PW-Net | Fidelity ProtoSAC | Prototypes sufficient | Training timesteps |\n|---|--:|--:|--:|--:|--:|--:|--:|\n");
        for p in &r.paper {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                p.env,
                opt_ms(&p.return_sac, 2),
                opt_ms(&p.return_shared_pw_net, 2),
                opt_ms(&p.return_protosac, 2),
                opt_ms(&p.fidelity_shared_pw_net, 3),
                opt_ms(&p.fidelity_protosac, 3),
                p.prototypes_sufficient.map(|k| k.to_string()).unwrap_or_else(|| "—".into()),
                p.timesteps.map(|k| k.to_string()).unwrap_or_else(|| "—".into()),
            );
        }
        let _ = writeln!(s, "\nSource: {}.", paper::SOURCE);
    }
    if !r.training_times.is_empty() {
        let _ = writeln!(
            s,
            "\n### Training time (paper Table 5)\n\n| {} |\n|---|--:|--:|--:|--:|--:|--:|--:|---|",
            super::TRAINING_TIME_HEADER.join(" | ")
        );
        for t in &r.training_times {
            let _ = writeln!(
                s,
                "| {} |",
                super::training_time_cells(t).iter().map(|c| cell(c)).collect::<Vec<_>>().join(" | ")
            );
        }
        let _ = writeln!(
            s,
            "\nOurs: wall time of each run's training loop (config.train_seconds, evaluations during training left out) on the CPU named. The paper's: Table 5 on {}, at Table 4's timesteps. Compare the ratios, not the minutes: machines and step budgets differ.",
            paper::TABLE5_MACHINE
        );
    }
    for m in &r.models {
        model(&mut s, m);
    }
    let _ =
        writeln!(s, "\n---\nComputed in {:.2} s. Generated by {} ({}).", r.elapsed_s, r.generator, r.format);
    s
}

fn model(s: &mut String, m: &ModelReport) {
    let _ = writeln!(
        s,
        "\n## {}\n\n{} · {} · training seed {} · {} steps · {} prototypes · `{}`\n\n{}\n",
        m.id, m.env, m.algo, m.seed, m.step, m.n_prototypes, m.path, m.which
    );
    let e = &m.evaluation;
    let _ = writeln!(
        s,
        "Evaluation: return {} over {} episodes.",
        fmt_ms(&MeanStd { mean: e.mean, std: e.std }, 2),
        e.returns.len()
    );
    let Some(p) = &m.protosac else {
        s.push_str("\nNo prototypes (SAC): returns only.\n");
        return;
    };
    let dir = folder(m);
    let f = &p.fidelity;
    let rz = &f.randomization;
    let _ = writeln!(
        s,
        "\n### Fidelity (Table 3)\n\n| Metric | Value |\n|---|--:|\n| Deviation without the most active prototype | {} |\n| States | {} |\n| Deletion AUC (by weight / random) | {} / {} |\n| Insertion AUC (by weight / random) | {} / {} |\n| Randomisation: mean TV of P | {} (needs ≥ {}) |\n| Randomisation: most active changed | {:.1}% |\n| Randomisation: action deviation | {} |\n| Randomisation check | {} |\n",
        fmt_ms(&f.fidelity, 4),
        f.n_states,
        fmt_f(f.deletion.auc, 4),
        fmt_f(f.deletion_random.auc, 4),
        fmt_f(f.insertion.auc, 4),
        fmt_f(f.insertion_random.auc, 4),
        fmt_f(rz.mean_weight_tv, 4),
        rz.min_tv,
        100.0 * rz.most_active_changed,
        fmt_f(rz.action_deviation, 4),
        if rz.passed { "passed" } else { "failed" }
    );
    s.push_str("| k | Remove top-k | Remove bottom-k | Gap |\n|--:|--:|--:|--:|\n");
    for g in &f.top_bottom {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            g.k,
            fmt_f(g.remove_top, 4),
            fmt_f(g.remove_bottom, 4),
            fmt_f(g.gap, 4)
        );
    }
    let _ = writeln!(s, "\n![deletion and insertion curves]({dir}/curves.svg)");
    s.push_str("\n### Pruning (Figure 5)\n\n");
    match &p.pruning {
        None => s.push_str("No pruning sweep in this report.\n"),
        Some(sw) => {
            let _ = writeln!(
                s,
                "Smallest number of prototypes keeping 95% of the return: **{}** of {}.\n\n![pruning curve]({dir}/pruning.svg)\n\n| Removed | Kept | Return |\n|--:|--:|--:|",
                sw.smallest_kept_95.map(|k| k.to_string()).unwrap_or_else(|| "—".into()),
                sw.n_prototypes
            );
            for pt in &sw.points {
                let _ = writeln!(
                    s,
                    "| {} | {} | {} |",
                    pt.removed,
                    pt.kept,
                    fmt_ms(&MeanStd { mean: pt.mean, std: pt.std }, 2)
                );
            }
        }
    }
    let t = &p.importance;
    let sym = t.symbol();
    let _ = writeln!(s, "\n### Top {} prototypes by {sym}\n", p.top.len());
    for fig in &m.figures.prototypes {
        let Some(c) = p.prototypes.iter().find(|c| c.index == fig.index) else { continue };
        let facts: Vec<String> = card_facts(p, c).into_iter().map(|(k, v)| format!("{k} = {v}")).collect();
        let _ = writeln!(s, "- **Prototype {}**: {}", c.index, facts.join(", "));
        if fig.state_png.is_some() {
            let _ = write!(s, "\n  ![source state of prototype {i}]({dir}/prototype-{i}.png) ", i = c.index);
        }
        if fig.gaussian_svg.is_some() {
            let _ = write!(
                s,
                "![action distribution of prototype {i}]({dir}/prototype-{i}-gaussian.svg)",
                i = c.index
            );
        }
        s.push_str("\n\n");
    }
    let _ = writeln!(
        s,
        "### {sym} distribution and drift\n\n{sym}: min {:.4}, mean {:.4}, max {:.4}; the top {} hold {:.1}% of the sum; effective number {:.2} of {}.\n\n![importance]({dir}/tau.svg)\n",
        t.min,
        t.mean,
        t.max,
        p.top.len(),
        100.0 * t.top_share,
        t.effective_number,
        t.values.len()
    );
    if let Some(d) = &p.drift {
        let _ = writeln!(
            s,
            "Drift from the nearest real state: mean {:.4} ± {:.4}, max {:.4}.\n\n![drift]({dir}/drift.svg)\n",
            d.mean, d.std, d.max
        );
    }
    let _ = writeln!(s, "| Index | {sym} | Drift | Source step |\n|--:|--:|--:|--:|");
    for c in &p.prototypes {
        let _ = writeln!(
            s,
            "| {} | {:.4} | {} | {} |",
            c.index,
            c.importance,
            c.drift.map(|d| format!("{d:.4}")).unwrap_or_else(|| "—".into()),
            c.source_step.map(|v| v.to_string()).unwrap_or_else(|| "—".into())
        );
    }
}
