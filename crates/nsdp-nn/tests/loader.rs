//! `Model::from_bytes` refuses every malformed model file (SPEC 3) with an error naming the tensor or
//! metadata key and what was expected against what was found.

use std::collections::HashMap;

use nsdp_nn::{portable_model_file, Config, LoadError, Model};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

/// The small golden configuration (`nsdp_ref.config.SMALL`): loads in milliseconds.
fn small() -> Config {
    Config::from_json(
        r#"{"encoder": {"npoints_per_layer": [512, 128, 32], "nneighbor": 16, "nneighbor_reduced": 10,
            "nfinal_transformers": 2, "d_transformer": 64, "d_reduced": 32, "full_SA": false},
            "decoder": {"dim_inp": 64, "dim": 48, "nneigh": 7, "hidden_dim": 32, "n_blocks": 3, "out_dim": 3}}"#,
    )
    .expect("small config")
}

fn good() -> Vec<u8> {
    portable_model_file(&small(), 4)
}

/// One tensor of a file: name, dtype, shape, little-endian bytes.
type Entry = (String, Dtype, Vec<usize>, Vec<u8>);

/// `bytes` rewritten after `edit` changed its tensors and metadata.
fn edited(bytes: &[u8], edit: impl FnOnce(&mut Vec<Entry>, &mut HashMap<String, String>)) -> Vec<u8> {
    let file = SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
    let mut metadata = header.metadata().clone().unwrap_or_default();
    let mut entries: Vec<Entry> =
        file.iter().map(|(n, v)| (n.to_string(), v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut entries, &mut metadata);
    let views = entries.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()));
    safetensors::tensor::serialize(views, Some(metadata)).unwrap()
}

fn load_error(bytes: &[u8]) -> LoadError {
    match Model::from_bytes(bytes) {
        Ok(_) => panic!("the file loaded"),
        Err(e) => e,
    }
}

/// The shape of tensor `name` in `bytes`.
fn shape_of(bytes: &[u8], name: &str) -> Vec<usize> {
    SafeTensors::deserialize(bytes).unwrap().tensor(name).unwrap().shape().to_vec()
}

const DECODER_WEIGHT: &str = "model_deform.decoder.fc_out.weight";

#[test]
fn the_unedited_file_loads() {
    let bytes = good();
    let model = Model::from_bytes(&bytes).expect("loads");
    assert_eq!(model.config, small());
    let same = edited(&bytes, |_, _| {});
    assert!(Model::from_bytes(&same).is_ok(), "a rewrite without edits still loads");
}

#[test]
fn a_missing_tensor_is_named_with_its_expected_shape() {
    let bytes = good();
    let names: Vec<String> = SafeTensors::deserialize(&bytes).unwrap().names().into_iter().map(String::from).collect();
    assert!(names.len() > 100, "{} tensors", names.len());
    // A weight, a bias, a BatchNorm statistic, in both networks.
    let picks = names
        .iter()
        .filter(|n| n.ends_with(".weight") || n.ends_with(".bias") || n.ends_with(".running_var"))
        .step_by(37)
        .chain(names.iter().filter(|n| n.as_str() == DECODER_WEIGHT));
    let mut tried = 0;
    for name in picks {
        let expected = shape_of(&bytes, name);
        let without = edited(&bytes, |t, _| t.retain(|e| &e.0 != name));
        let err = load_error(&without);
        match &err {
            LoadError::Missing { name: n, expected: e } => {
                assert_eq!(n, name);
                // Conv1d weights are stored `[out, in, 1]` and requested as linears `[out, in]`.
                assert_eq!(e[..], expected[..e.len()], "{name}");
            }
            other => panic!("{name}: {other:?}"),
        }
        let msg = err.to_string();
        assert!(msg.contains(name.as_str()) && msg.contains("expected shape"), "{msg}");
        tried += 1;
    }
    assert!(tried >= 4, "{tried}");
}

#[test]
fn an_unexpected_tensor_is_named() {
    let extra = "model_deform.decoder.extra_head.weight";
    let bytes = edited(&good(), |t, _| t.push((extra.into(), Dtype::F32, vec![2], vec![0; 8])));
    let err = load_error(&bytes);
    assert_eq!(err, LoadError::Unexpected(vec![extra.to_string()]));
    let msg = err.to_string();
    assert!(msg.contains(extra) && msg.contains("1 tensor(s)"), "{msg}");
}

#[test]
fn batchnorm_step_counters_are_ignored_whatever_their_dtype() {
    // A PyTorch state dict stores them as int64 scalars; SPEC 3 drops them.
    let name = "model_canonicalize.encoder.transformer_begin.bn.num_batches_tracked";
    let bytes = edited(&good(), |t, _| t.push((name.into(), Dtype::I64, vec![], 7i64.to_le_bytes().to_vec())));
    let model = Model::from_bytes(&bytes).expect("loads");
    let plain = Model::from_bytes(&good()).unwrap();
    assert_eq!(model.parameters, plain.parameters, "the counter is no parameter");
}

#[test]
fn a_wrong_shape_names_the_tensor_and_both_shapes() {
    let bytes = good();
    let found = shape_of(&bytes, DECODER_WEIGHT);
    let bytes = edited(&bytes, |t, _| {
        let e = t.iter_mut().find(|e| e.0 == DECODER_WEIGHT).unwrap();
        e.2 = vec![found[0], found[1] - 1];
        e.3.truncate(e.3.len() - 4 * found[0]);
    });
    let err = load_error(&bytes);
    let wrong = vec![found[0], found[1] - 1];
    assert_eq!(err, LoadError::Shape { name: DECODER_WEIGHT.into(), expected: found.clone(), found: wrong.clone() });
    let msg = err.to_string();
    assert!(msg.contains(DECODER_WEIGHT) && msg.contains(&format!("{found:?}")), "{msg}");
    assert!(msg.contains(&format!("{wrong:?}")), "{msg}");
}

#[test]
fn a_config_contradicting_the_shapes_names_the_first_tensor_it_disagrees_with() {
    let mut wider = small();
    wider.decoder.hidden_dim += 1;
    let bytes = edited(&good(), |_, m| {
        m.insert("nsdp.config".into(), wider.to_json());
    });
    match load_error(&bytes) {
        LoadError::Shape { name, expected, found } => {
            assert!(name.contains(".decoder."), "{name}");
            assert!(expected.contains(&33) && found.contains(&32), "{name}: {expected:?} vs {found:?}");
        }
        other => panic!("{other:?}"),
    }
    let mut more_blocks = small();
    more_blocks.decoder.n_blocks += 1;
    let bytes = edited(&good(), |_, m| {
        m.insert("nsdp.config".into(), more_blocks.to_json());
    });
    match load_error(&bytes) {
        LoadError::Missing { name, .. } => {
            assert!(name.contains(".decoder.blocks.3.") || name.contains(".decoder.fc_c.3."), "{name}")
        }
        other => panic!("{other:?}"),
    }
    let mut fewer_blocks = small();
    fewer_blocks.decoder.n_blocks -= 1;
    let bytes = edited(&good(), |_, m| {
        m.insert("nsdp.config".into(), fewer_blocks.to_json());
    });
    match load_error(&bytes) {
        LoadError::Unexpected(names) => {
            assert!(
                !names.is_empty()
                    && names.iter().all(|n| n.contains(".decoder.blocks.2.") || n.contains(".decoder.fc_c.2.")),
                "{names:?}"
            )
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn bad_or_missing_metadata_names_the_key() {
    let cases: Vec<(&str, Option<&str>, &str)> = vec![
        ("nsdp.config", None, "missing `nsdp.config`"),
        ("nsdp.config", Some("{not json"), "nsdp.config:"),
        ("nsdp.config", Some(r#"{"encoder": {}}"#), "nsdp.config:"),
        ("nsdp.format", None, "missing `nsdp.format`"),
        ("nsdp.format", Some("2"), "nsdp.format is `2`, this nsdp reads `1`"),
        ("nsdp.output", Some("offset"), "nsdp.output is `offset`, nsdp needs `position`"),
    ];
    for (key, value, expect) in cases {
        let bytes = edited(&good(), |_, m| match value {
            Some(v) => {
                m.insert(key.into(), v.into());
            }
            None => {
                m.remove(key);
            }
        });
        let err = load_error(&bytes);
        assert!(matches!(err, LoadError::Metadata(_)), "{key}={value:?}: {err:?}");
        let msg = err.to_string();
        assert!(msg.contains(expect), "{key}={value:?}: {msg}");
    }
    // An unknown field and an inconsistent config are refused by name too.
    let mut json: serde_json::Value = serde_json::from_str(&small().to_json()).unwrap();
    json["decoder"]["dropout"] = 0.1.into();
    let bytes = edited(&good(), |_, m| {
        m.insert("nsdp.config".into(), json.to_string());
    });
    let msg = load_error(&bytes).to_string();
    assert!(msg.contains("nsdp.config") && msg.contains("dropout"), "{msg}");
    let mut bad = small();
    bad.decoder.dim_inp = 63;
    let bytes = edited(&good(), |_, m| {
        m.insert("nsdp.config".into(), bad.to_json());
    });
    let msg = load_error(&bytes).to_string();
    assert!(msg.contains("decoder.dim_inp (63) must equal encoder.d_transformer (64)"), "{msg}");
    // No `__metadata__` at all.
    let good = good();
    let file = SafeTensors::deserialize(&good).unwrap().tensors();
    let bare = safetensors::tensor::serialize(file, None).unwrap();
    assert_eq!(load_error(&bare), LoadError::Metadata("missing `nsdp.format`".into()));
}

#[test]
fn a_wrong_dtype_names_the_tensor_and_the_dtype() {
    for (dtype, width) in [(Dtype::F64, 8), (Dtype::I32, 4), (Dtype::U8, 1)] {
        let bytes = edited(&good(), |t, _| {
            let e = t.iter_mut().find(|e| e.0 == DECODER_WEIGHT).unwrap();
            e.1 = dtype;
            e.3 = vec![0; e.3.len() / 4 * width];
        });
        let err = load_error(&bytes);
        assert_eq!(err, LoadError::Dtype { name: DECODER_WEIGHT.into(), dtype: format!("{dtype:?}") });
        let msg = err.to_string();
        assert!(msg.contains(DECODER_WEIGHT) && msg.contains(&format!("{dtype:?}")), "{msg}");
        assert!(msg.contains("F32, F16, BF16"), "{msg}");
    }
}

#[test]
fn half_precision_tensors_are_widened() {
    // 1.5 and -0.25 are exact in f16 and bf16.
    let values = [1.5f32, -0.25];
    let bytes = edited(&good(), |t, _| {
        let e = t.iter_mut().find(|e| e.0 == DECODER_WEIGHT).unwrap();
        let n = e.3.len() / 4;
        e.1 = Dtype::BF16;
        e.3 = (0..n).flat_map(|i| ((values[i % 2].to_bits() >> 16) as u16).to_le_bytes()).collect();
    });
    assert!(Model::from_bytes(&bytes).is_ok(), "bf16");
    let bytes = edited(&good(), |t, _| {
        let e = t.iter_mut().find(|e| e.0 == DECODER_WEIGHT).unwrap();
        let n = e.3.len() / 4;
        e.1 = Dtype::F16;
        // f16 1.5 = 0x3e00, -0.25 = 0xb400.
        e.3 = (0..n).flat_map(|i| [0x3e00u16, 0xb400][i % 2].to_le_bytes()).collect();
    });
    assert!(Model::from_bytes(&bytes).is_ok(), "f16");
}

#[test]
fn bytes_that_are_no_safetensors_file_are_refused() {
    for bytes in [&b""[..], b"garbage", &[0xff; 16][..]] {
        assert!(matches!(load_error(bytes), LoadError::NotSafetensors(_)), "{bytes:?}");
    }
    let good = good();
    let cut = &good[..good.len() - 5];
    assert!(matches!(load_error(cut), LoadError::NotSafetensors(_)));
}
