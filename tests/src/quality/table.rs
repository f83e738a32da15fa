//! The per-class table of a [`Quality`]: rows (region × figure) against columns (before,
//! ours, final mesh, Telea, truth), as HTML for `report` and as Markdown for
//! `docs/quality.md`.

use super::{Figures, MaskScores, Quality, REGIONS};

/// One row of the table: a figure of a region.
struct Row {
    label: &'static str,
    unit: &'static str,
    /// What the truth scores (the column every method is judged against).
    truth: &'static str,
    get: fn(&Figures) -> Option<f64>,
    /// Formats a value.
    fmt: fn(f64) -> String,
}

fn f3(v: f64) -> String {
    format!("{v:.3}")
}
fn f2(v: f64) -> String {
    format!("{v:.2}")
}
fn f1(v: f64) -> String {
    format!("{v:.1}")
}
fn pct(v: f64) -> String {
    format!("{:.1}", 100.0 * v)
}

fn rows(region: &str) -> Vec<Row> {
    let mut r = vec![];
    let height = Row {
        label: "height RMSE",
        unit: "m",
        truth: "0",
        get: |f| f.height_rmse_m,
        fmt: f3,
    };
    let psnr = Row {
        label: "colour PSNR",
        unit: "dB",
        truth: "∞",
        get: |f| Some(f.color_psnr_db).filter(|v| v.is_finite()),
        fmt: f1,
    };
    let tex = Row {
        label: "texture ratio",
        unit: "",
        truth: "1",
        get: |f| f.texture_ratio,
        fmt: f2,
    };
    let edge = Row {
        label: "edge F1",
        unit: "",
        truth: "1",
        get: |f| f.edge_f1,
        fmt: f2,
    };
    if region == "shadows" {
        r.push(Row {
            label: "heights changed",
            unit: "%",
            truth: "0",
            get: |f| f.heights_changed_frac,
            fmt: pct,
        });
        r.push(Row {
            label: "heights moved > 1 mm",
            unit: "%",
            truth: "0",
            get: |f| f.heights_moved_frac,
            fmt: pct,
        });
        r.push(Row {
            label: "largest height change",
            unit: "m",
            truth: "0",
            get: |f| f.height_change_max_m,
            fmt: f3,
        });
    } else {
        r.push(height);
        r.push(Row {
            label: "worst height error",
            unit: "m",
            truth: "0",
            get: |f| f.height_max_m,
            fmt: f2,
        });
    }
    r.extend([psnr, tex, edge]);
    if region == "vessel" {
        r.push(Row {
            label: "wrong surface",
            unit: "% of hull",
            truth: "0",
            get: |f| f.wrong_surface_frac,
            fmt: pct,
        });
        r.push(Row {
            label: "hidden quay edge, mean error",
            unit: "px",
            truth: "0",
            get: |f| f.quay_edge_mean_px,
            fmt: f2,
        });
        r.push(Row {
            label: "hidden quay edge, worst error",
            unit: "px",
            truth: "0",
            get: |f| f.quay_edge_max_px,
            fmt: f1,
        });
        r.push(Row {
            label: "stray edge under the hull, worst",
            unit: "px",
            truth: "0",
            get: |f| f.quay_edge_spurious_max_px,
            fmt: f1,
        });
    }
    r
}

/// Column titles of the methods present.
fn title(m: &str) -> &str {
    match m {
        "before" => "before",
        "ours" => "ours (inpainted)",
        "final_mesh" => "ours (final mesh)",
        "telea" => "OpenCV Telea",
        other => other,
    }
}

fn region_title(q: &Quality, r: &str) -> String {
    let reg = &q.regions[r];
    let area = reg.pixels as f64 * q.gsd_m * q.gsd_m;
    let what = match r {
        "occluders" => "all occluders".to_string(),
        "shadows" => "shadow-only pixels".to_string(),
        c => format!("{c} ({} objects)", reg.instances),
    };
    format!("{what}, {area:.0} m²")
}

/// `[(region title, [(label, unit, truth, [cells])])]` of the regions present.
#[allow(clippy::type_complexity)]
fn cells(q: &Quality) -> Vec<(String, Vec<(String, String, Vec<String>)>)> {
    REGIONS
        .iter()
        .filter(|r| q.regions.get(**r).is_some_and(|g| g.pixels > 0))
        .map(|&r| {
            let lines = rows(r)
                .into_iter()
                .map(|row| {
                    let mut v: Vec<String> = q
                        .methods
                        .iter()
                        .map(|m| q.get(r, m).and_then(row.get).map_or("–".into(), row.fmt))
                        .collect();
                    v.push(row.truth.to_string());
                    let label = if row.unit.is_empty() {
                        row.label.to_string()
                    } else {
                        format!("{} ({})", row.label, row.unit)
                    };
                    (label, row.unit.to_string(), v)
                })
                .collect();
            (region_title(q, r), lines)
        })
        .collect()
}

/// The table as HTML (`<table class="q">…</table>`).
pub fn html(q: &Quality) -> String {
    let mut s = String::from("<table class=\"q\">\n<tr><th>region</th><th>figure</th>");
    for m in &q.methods {
        s += &format!("<th>{}</th>", title(m));
    }
    s += "<th>truth</th></tr>\n";
    for (region, lines) in cells(q) {
        for (k, (label, _, v)) in lines.iter().enumerate() {
            s += "<tr>";
            if k == 0 {
                s += &format!("<th rowspan=\"{}\" class=\"rg\">{region}</th>", lines.len());
            }
            s += &format!("<td>{label}</td>");
            for (j, c) in v.iter().enumerate() {
                let cls = match q.methods.get(j).map(String::as_str) {
                    Some("ours") | Some("final_mesh") => " class=\"ours\"",
                    _ => "",
                };
                s += &format!("<td{cls}>{c}</td>");
            }
            s += "</tr>\n";
        }
    }
    s + "</table>\n"
}

/// The table as Markdown.
pub fn markdown(q: &Quality) -> String {
    let mut s = String::from("| region | figure |");
    for m in &q.methods {
        s += &format!(" {} |", title(m));
    }
    s += " truth |\n|---|---|";
    for _ in 0..=q.methods.len() {
        s += "---:|";
    }
    s += "\n";
    for (region, lines) in cells(q) {
        for (k, (label, _, v)) in lines.iter().enumerate() {
            let r = if k == 0 { region.as_str() } else { "" };
            s += &format!("| {r} | {label} | {} |\n", v.join(" | "));
        }
    }
    if let Some(m) = &q.masks {
        s += &format!("\nMasks against the truth: {}.\n", masks_sentence(m));
    }
    s
}

/// The masks' scores in one sentence (no leading capital, no full stop), for the Markdown
/// table and the report's page alike.
pub fn masks_sentence(m: &MaskScores) -> String {
    format!(
        "occluder IoU {:.3} (precision {:.3}, recall {:.3}){}; footprint covered per class: {}",
        m.occluder_iou,
        m.occluder_precision,
        m.occluder_recall,
        m.shadow_iou
            .map_or(String::new(), |v| format!(", shadow IoU {v:.3}")),
        m.class_recall
            .iter()
            .map(|(k, v)| format!("{k} {:.1} %", 100.0 * v))
            .collect::<Vec<_>>()
            .join(", ")
    )
}
