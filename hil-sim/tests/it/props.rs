//! Property tests: no input panics the scene loader or the devices, and every hit the ray
//! caster reports is geometrically consistent.

use apache_hil_sim::lrf::{Lrf, LrfConfig};
use apache_hil_sim::rmld::{Rmld, RmldConfig};
use apache_hil_sim::scene::Scene;
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn scene_loader_never_panics(text in "\\PC{0,400}") {
        let _ = Scene::from_toml_str(&text, "fuzz.toml");
    }

    #[test]
    fn scene_loader_never_panics_on_near_valid_files(
        cut in 0usize..2000,
        junk in "[\\[\\]=\"{},.0-9a-z \n-]{0,20}",
    ) {
        let base = include_str!("../../scenes/paper-lab.toml");
        let cut = cut.min(base.len());
        let cut = (0..=cut).rev().find(|&i| base.is_char_boundary(i)).unwrap_or(0);
        let text = format!("{}{}{}", &base[..cut], junk, &base[cut..]);
        let _ = Scene::from_toml_str(&text, "fuzz.toml");
    }

    #[test]
    fn hits_lie_on_the_ray_and_face_it(pan in -60.0f64..60.0, tilt in -60.0f64..60.0) {
        let s = Scene::paper_lab();
        let d = s.beam_dir(pan, tilt);
        prop_assert!((d.norm() - 1.0).abs() < 1e-12);
        if let Some(h) = s.cast(s.head.position, d) {
            prop_assert!(h.range_m > 0.0);
            let on_ray = s.head.position + d * h.range_m;
            prop_assert!((on_ray - h.point).norm() < 1e-9);
            prop_assert!((h.normal.norm() - 1.0).abs() < 1e-9);
            prop_assert!(h.normal.dot(&d) <= 1e-12);
            // The column to the hit holds at least the ambient background.
            let c = s.column_ppm_m(s.head.position, d, h.range_m);
            prop_assert!(c >= s.inspection.ambient_ppm * h.range_m - 1e-9);
        }
    }

    #[test]
    fn devices_survive_any_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let s = Scene::paper_lab();
        let mut lrf = Lrf::new(LrfConfig::default(), 1);
        let mut rmld = Rmld::new(RmldConfig::default(), 1);
        lrf.push_rx(&bytes);
        rmld.push_rx(&bytes);
        lrf.step(0.2, 0.0, 0.0, &s);
        rmld.step(0.2, 0.0, 0.0, &s);
        let mut out = Vec::new();
        lrf.drain_tx(&mut out);
        rmld.drain_tx(&mut out);
    }
}
