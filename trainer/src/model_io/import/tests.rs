use super::*;

fn named(shape: &[usize]) -> Named {
    Named {
        shape: shape.to_vec(),
        data: vec![0.0; shape.iter().product()],
        origin: "test".into(),
    }
}

#[test]
fn a_panic_while_reading_becomes_an_error_with_its_message() {
    let e = without_panics(|| -> u32 { panic!("boom {}", 7) }).unwrap_err();
    assert!(e.starts_with("boom 7 at "), "{e}");
    assert!(e.contains("import/tests.rs"), "{e}");
    assert_eq!(without_panics(|| 5), Ok(5));
    // Outside the guard, panics still unwind as before.
    assert!(std::panic::catch_unwind(|| panic!("after")).is_err());
}

#[test]
fn dropout_layout_is_renamed() {
    let mut t = BTreeMap::new();
    for i in ["0", "2", "4", "6", "8"] {
        t.insert(format!("sf1.SF.{i}.weight"), named(&[1]));
        t.insert(format!("sf1.SF.{i}.bias"), named(&[1]));
    }
    t.insert("sf2.SF.0.weight".into(), named(&[1]));
    t.insert("sf2.SF.2.weight".into(), named(&[1]));
    undo_dropout_indices(&mut t);
    let keys: Vec<&str> = t.keys().map(String::as_str).collect();
    assert_eq!(
        keys,
        [
            "sf1.SF.0.bias",
            "sf1.SF.0.weight",
            "sf1.SF.1.bias",
            "sf1.SF.1.weight",
            "sf1.SF.3.bias",
            "sf1.SF.3.weight",
            "sf1.SF.4.bias",
            "sf1.SF.4.weight",
            "sf1.SF.6.bias",
            "sf1.SF.6.weight",
            // Not the full dropout layout: left alone.
            "sf2.SF.0.weight",
            "sf2.SF.2.weight",
        ]
    );
}

#[test]
fn fitting_shapes_finds_the_env() {
    let mut t = BTreeMap::new();
    for (name, [r, c]) in model_table(ModelKind::Composition, 10, 2, 5, Arch::REFERENCE) {
        let shape = if is_vector(name) {
            vec![r as usize]
        } else {
            vec![r as usize, c as usize]
        };
        t.insert(name.to_string(), named(&shape));
    }
    assert_eq!(
        fitting_shapes(ModelKind::Composition, &t),
        [(EnvId::Pointer2d, FeatureSet::Regular)]
    );
}
