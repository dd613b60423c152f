//! `pipeflow validate --markdown PAGE`: each case's quantities against their references.

use super::cell;
use crate::validate::CaseResult;

pub fn table(results: &[CaseResult]) -> String {
    let mut t = String::from("| case | quantity | value | reference | relative error | tolerance | passed | seconds |\n| --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for r in results {
        for (k, q) in r.quantities.iter().enumerate() {
            let (case, seconds) = if k == 0 { (r.name.as_str(), cell(r.wall_s)) } else { ("", String::new()) };
            let passed = if q.tolerance.is_nan() {
                "(reported)"
            } else if q.passed {
                "yes"
            } else {
                "**no**"
            };
            t.push_str(&format!("| {case} | {} | {} | {} | {} | {} | {passed} | {seconds} |\n", q.name.replace('|', "\\|"), cell(q.value), cell(q.reference), cell(q.rel_error), cell(q.tolerance)));
        }
    }
    let passed = results.iter().filter(|r| r.passed).count();
    t.push_str(&format!("\n{passed} of {} cases passed.\n", results.len()));
    t
}
