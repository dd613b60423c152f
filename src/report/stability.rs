//! `pipeflow bench stability --markdown PAGE`: each stress setting's outcome.

use super::cell;
use crate::bench::stability::StabilityRow;

pub fn table(rows: &[StabilityRow]) -> String {
    let mut t = String::from("| setting | backend | disks | steps | overlap / R | KE / ref | budget excess | residual | contact it. | rigidity | CFL | Re_p | stable | accurate |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    let yes = |b: bool| if b { "yes" } else { "**no**" };
    for r in rows {
        t.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.setting,
            r.backend,
            r.particles,
            r.steps_done,
            cell(r.max_overlap_over_r),
            cell(r.max_kinetic_energy_over_ref),
            cell(r.max_budget_excess),
            cell(r.max_relative_residual),
            r.max_contact_iterations,
            cell(r.rigidity_residual),
            cell(r.max_cfl),
            cell(r.max_particle_reynolds),
            yes(r.stable),
            yes(r.accurate)
        ));
    }
    let errors: Vec<String> = rows.iter().filter_map(|r| r.error.as_ref().map(|e| format!("- {} ({}): {e}", r.setting, r.backend))).collect();
    if !errors.is_empty() {
        t.push_str("\nStopped runs:\n\n");
        t.push_str(&errors.join("\n"));
        t.push('\n');
    }
    t
}
