//! Validation cases small enough for CI, run through the same code as `pipeflow validate`.

use pipeflow::validate::run_case;

fn assert_case(name: &str) {
    let r = run_case(name).unwrap();
    for q in &r.quantities {
        println!("{name}: {} = {:.6e} (reference {:.6e}, rel. error {:.3e}, tolerance {:.1e})", q.name, q.value, q.reference, q.rel_error, q.tolerance);
    }
    for n in &r.notes {
        println!("{name}: {n}");
    }
    assert!(r.passed, "{name} failed: {:?}", r.quantities.iter().filter(|q| !q.passed).collect::<Vec<_>>());
}

#[test]
fn poiseuille_is_exact() {
    assert_case("poiseuille");
}

#[test]
fn mms_stokes_converges_at_the_taylor_hood_rates() {
    assert_case("mms-stokes");
}

#[test]
fn the_rigid_velocity_converges_as_o_eps_with_the_penalty() {
    assert_case("penalty-convergence");
}
