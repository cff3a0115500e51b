//! EMI registration on seeded synthetic pairs (the fast 5-pair version; the 50-pair
//! evaluation with figures is `cargo bench -p apache-analysis --bench fusion -- eval`).

use apache_analysis::fusion::register::{
    corner_error, register, RegisterError, RegisterOptions, Similarity, TransformModel,
};
use apache_analysis::fusion::synth::synth_pair;
use apache_analysis::fusion::ImageF32;

#[test]
fn emi_registers_most_of_five_seeded_pairs() {
    let mut good = 0;
    for seed in 100..105 {
        let p = synth_pair(seed);
        let r = register(&p.visual, &p.thermal, &RegisterOptions::default()).unwrap();
        let e = corner_error(&r.homography, &p.truth.homography(), 382, 288);
        println!("seed {seed}: corner error {e:.3} px");
        if e < 1.0 {
            good += 1;
        }
    }
    assert!(good >= 4, "{good}/5 pairs registered to < 1 px");
}

#[test]
fn threads_do_not_change_the_registration() {
    // The finest level's evaluations are split over two threads and the candidates spread
    // over up to four; every figure must match the single-threaded run exactly.
    let p = synth_pair(3);
    for model in [TransformModel::Similarity, TransformModel::Perspective] {
        let run = |threads| {
            let opts = RegisterOptions {
                model,
                threads,
                ..RegisterOptions::default()
            };
            register(&p.visual, &p.thermal, &opts).unwrap()
        };
        let one = run(1);
        for threads in [2, 3, 4] {
            assert_eq!(run(threads), one, "{model:?}, {threads} threads");
        }
    }
}

#[test]
fn perspective_refinement_keeps_a_similarity_pair_registered() {
    let p = synth_pair(42);
    let opts = RegisterOptions {
        model: TransformModel::Perspective,
        init: Some(Similarity::IDENTITY),
        ..RegisterOptions::default()
    };
    let r = register(&p.visual, &p.thermal, &opts).unwrap();
    let e = corner_error(&r.homography, &p.truth.homography(), 382, 288);
    assert!(e < 1.5, "corner error {e}");
    assert!((r.homography[(2, 2)] - 1.0).abs() < 1e-12);
}

#[test]
fn degenerate_inputs_are_typed_errors() {
    let flat = ImageF32::filled(64, 48, 3.0);
    let p = synth_pair(3);
    assert!(matches!(
        register(&p.visual, &flat, &RegisterOptions::default()),
        Err(RegisterError::Flat { which: "thermal" })
    ));
    let tiny = ImageF32::filled(8, 8, 1.0);
    assert!(matches!(
        register(&tiny, &p.thermal, &RegisterOptions::default()),
        Err(RegisterError::TooSmall { .. })
    ));
    let bad = RegisterOptions {
        init: Some(Similarity {
            scale: -1.0,
            ..Similarity::IDENTITY
        }),
        ..RegisterOptions::default()
    };
    assert!(matches!(
        register(&p.visual, &p.thermal, &bad),
        Err(RegisterError::BadInit(_))
    ));
    let nan = ImageF32::filled(64, 48, f32::NAN);
    assert!(register(&p.visual, &nan, &RegisterOptions::default()).is_err());
}
