//! Stage 1 on the demo phantom (resampled by the volume module, as `--demo` does).

use mmvi::transform::{self, ClusterTarget, NoProgress, TransformOptions, WeightOptions};
use mmvi::volume::{phantom, resample};

fn phantom_volume(size: usize) -> mmvi::volume::ResampledVolume {
    resample::to_reference(&phantom::phantom(size), resample::DEFAULT_MAX_VOXELS).expect("phantom resamples")
}

fn ids(c: &transform::ClusteredVolume) -> Vec<u32> {
    (0..c.ids.len()).map(|i| c.ids.get(i)).collect()
}

#[test]
fn weighting_a_modality_lowers_its_error_on_the_phantom() {
    // The paper's Fig. 8: the weighted modality keeps more of its detail at the same K.
    let v = phantom_volume(40);
    let k = 48;
    let plain = TransformOptions { target: ClusterTarget::Clusters(k), ..TransformOptions::default() };
    let (pc, a) = transform::transform(&v, &plain, &NoProgress).unwrap();
    let mri = |r: &[transform::ModalityError]| r.iter().find(|m| m.name == "MRI").unwrap().clone();

    // A user factor on MRI: its plain NAE falls.
    let user = WeightOptions { user: vec![("MRI".into(), 8.0)], ..Default::default() };
    let (_, b) =
        transform::transform(&v, &TransformOptions { weights: user, ..plain.clone() }, &NoProgress).unwrap();
    assert_eq!(a.clusters, b.clusters);
    let (ea, eb) = (mri(&a.per_modality).nae, mri(&b.per_modality).nae);
    assert!(eb < 0.85 * ea, "user weight: MRI NAE {eb} should fall clearly below {ea}");

    // Occlusion weights with the emphasis on MRI: the MRI error where the weights say it
    // matters (weighted by them) falls against the unweighted clustering measured the same way.
    let occ = WeightOptions {
        scheme: "occlusion".parse().unwrap(),
        user: vec![("MRI".into(), 8.0)],
        ..Default::default()
    };
    let (oc, _) =
        transform::transform(&v, &TransformOptions { weights: occ.clone(), ..plain.clone() }, &NoProgress)
            .unwrap();
    let w = transform::weights::compute_weights(&v, &occ, &|| ()).unwrap();
    let with = mri(&transform::error_report(&v, &oc.table, &ids(&oc), &w).modalities).weighted_nae;
    let without = mri(&transform::error_report(&v, &pc.table, &ids(&pc), &w).modalities).weighted_nae;
    assert!(
        with < 0.85 * without,
        "occlusion weights: weighted MRI error {with} should fall clearly below {without}"
    );
}

#[test]
fn phantom_labels_stay_labels_and_metadata_survives() {
    let v = phantom_volume(32);
    let o = TransformOptions { target: ClusterTarget::Clusters(40), ..TransformOptions::default() };
    let (c, r) = transform::transform(&v, &o, &NoProgress).unwrap();
    assert_eq!(r.modalities, 4);
    let labels = v.channels.iter().position(|ch| ch.labels).expect("a label modality");
    let values: std::collections::BTreeSet<u32> =
        v.channels[labels].data.iter().map(|x| (x * 65535.0).round() as u32).collect();
    for k in 0..c.clusters() {
        let t = c.table.row(k)[labels] as u32;
        assert!(
            values.iter().any(|&l| l.abs_diff(t) <= 1),
            "cluster {k}: {t} is not one of the labels {values:?}"
        );
    }
    for (m, ch) in c.modalities.iter().zip(&v.channels) {
        assert_eq!(
            (&m.name, m.window, m.value_range, m.labels),
            (&ch.name, ch.window, ch.value_range, ch.labels)
        );
    }
    assert_eq!(c.world_from_voxel(), v.grid.world_from_voxel());
}
