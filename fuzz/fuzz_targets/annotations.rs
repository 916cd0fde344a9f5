#![no_main]
//! `annotations.json`: any text parses or gives an error; what parses is
//! validated against a tetrahedron and reads back as written.

use fauna::annotations::Annotations;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let Ok(annotations) = Annotations::from_json(text) else {
        return;
    };
    let _ = annotations.validate(&fauna_fuzz::tetrahedron());
    let written = serde_json::to_string(&annotations).expect("annotations serialise");
    assert_eq!(Annotations::from_json(&written).ok(), Some(annotations));
});
