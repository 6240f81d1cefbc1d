//! The parameter blocks against the WGSL structs the kernels read them as: the kernels of each
//! objective are assembled as the backend compiles them and parsed with naga, whose layout of
//! every block struct (its members' names and offsets, its size) must be the `#[repr(C)]` Rust
//! struct's, field for field; and the parameter buffer's words must start where the blocks end.

use std::mem::{offset_of, size_of};

use naga::{Module, TypeInner};

use super::blocks::{IterationBlock, ModelBlock};
use super::kernels::{BLOCK_WORDS_MAX, ParamsBinding, kernel_source};
use crate::objective::{ContouringBlock, FeasibilityBlock, GateProgressBlock, TrackingBlock};

/// A struct's size and its members' names and byte offsets, in declaration order.
type Layout = (usize, Vec<(String, usize)>);

/// The layout of Rust struct `$t`, listing every one of its `$field`s.
macro_rules! rust_layout {
    ($t:ty { $($field:ident),* $(,)? }) => {
        (
            size_of::<$t>(),
            vec![$((stringify!($field).to_owned(), offset_of!($t, $field))),*],
        )
    };
}

/// The kernels with the objective twin `twin`, parsed.
fn kernels(twin: &str) -> Module {
    let source = kernel_source(ParamsBinding::Uniform { vec4s: 4096 }, twin);
    naga::front::wgsl::parse_str(&source)
        .unwrap_or_else(|e| panic!("{}", e.emit_to_string(&source)))
}

/// The layout naga gives the WGSL struct `name` of `module`.
fn wgsl_layout(module: &Module, name: &str) -> Layout {
    let (_, ty) = module
        .types
        .iter()
        .find(|(_, ty)| ty.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("no struct {name} in the kernels"));
    let TypeInner::Struct { members, span } = &ty.inner else {
        panic!("{name} is not a struct");
    };
    let members = members
        .iter()
        .map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize))
        .collect();
    (*span as usize, members)
}

/// How the WGSL struct `name` differs from the Rust layout `rust`, if it does.
fn mismatch(module: &Module, name: &str, rust: &Layout) -> Option<String> {
    let wgsl = wgsl_layout(module, name);
    (wgsl != *rust).then(|| {
        format!(
            "{name}: WGSL size {} and (member, offset) {:?}, Rust size {} and {:?}",
            wgsl.0, wgsl.1, rust.0, rust.1
        )
    })
}

fn feasibility_layout() -> Layout {
    rust_layout!(FeasibilityBlock {
        rate_max,
        rate_weight,
        ground_margin,
        ground_weight,
        crash_penalty,
        nearby,
        _pad0,
        _pad1,
    })
}

fn iteration_layout() -> Layout {
    rust_layout!(IterationBlock {
        x0_p,
        x0_v,
        x0_q,
        x0_w,
        x0_t,
        sigma,
        model,
        samples,
        horizon,
        seed,
        iteration,
        hold_steps,
        objective_offset,
        inv_lambda,
        dt,
        blocks,
        dt_growth,
        _pad1,
        _pad2,
        aux,
    })
}

/// `Blocks`, the feasibility cost's block and the objective's (of `objective_size` bytes) one
/// after the other, and `Params`, the buffer they lead: the words start where they end.
fn blocks_and_params(objective_size: usize) -> [(&'static str, Layout); 2] {
    let feasibility = size_of::<FeasibilityBlock>();
    let blocks = feasibility + objective_size;
    let member = |name: &str, offset: usize| (name.to_owned(), offset);
    [
        (
            "Blocks",
            (
                blocks,
                vec![member("feasibility", 0), member("objective", feasibility)],
            ),
        ),
        (
            "Params",
            (
                blocks + 16 * (4096 - BLOCK_WORDS_MAX / 4),
                vec![member("blocks", 0), member("words", blocks)],
            ),
        ),
    ]
}

#[test]
fn every_parameter_block_is_laid_out_as_its_wgsl_struct() {
    let objectives = [
        (
            include_str!("../../../shaders/gate_progress.wgsl"),
            rust_layout!(GateProgressBlock {
                gates,
                passed,
                previous,
                linear_weight,
                q_near,
                near_radius,
                center_weight,
                miss_penalty,
                miss_radius,
                clearance,
                free_radius,
                time_weight,
                time_accel,
                time_aim,
                ctg_weight,
                ctg_accel,
                ctg_gravity,
                ctg_rows,
                passes_left,
                _pad1,
            }),
        ),
        (
            include_str!("../../../shaders/tracking.wgsl"),
            rust_layout!(TrackingBlock {
                horizon,
                position,
                velocity,
                attitude,
                body_rate,
                input,
                terminal,
                _pad0,
            }),
        ),
        (
            include_str!("../../../shaders/contouring.wgsl"),
            rust_layout!(ContouringBlock {
                theta0,
                speed0,
                dt,
                points,
                lag,
                contour,
                body_rate,
                progress_accel,
                thrust_rate,
                progress,
                speed_max,
                _pad0,
            }),
        ),
    ];
    let model = rust_layout!(ModelBlock {
        torque_gain,
        gyro_gain,
        drag,
        mass_gravity,
        limits,
    });
    for (twin, objective) in objectives {
        let module = kernels(twin);
        // Blocks of whole vec4s: the next block starts where this one ends in either language.
        assert_eq!(objective.0 % 16, 0, "{objective:?}");
        assert!(objective.0 + size_of::<FeasibilityBlock>() <= 4 * BLOCK_WORDS_MAX);
        let problems: Vec<String> = [
            ("ObjectiveParams", objective.clone()),
            ("FeasibilityParams", feasibility_layout()),
            ("Model", model.clone()),
            ("Iteration", iteration_layout()),
        ]
        .into_iter()
        .chain(blocks_and_params(objective.0))
        .collect::<Vec<_>>()
        .iter()
        .filter_map(|(name, rust)| mismatch(&module, name, rust))
        .collect();
        assert!(problems.is_empty(), "{}", problems.join("\n"));
    }
}

#[test]
fn a_block_that_disagrees_with_its_wgsl_struct_is_caught() {
    let module = kernels(include_str!("../../../shaders/tracking.wgsl"));
    let right = rust_layout!(TrackingBlock {
        horizon,
        position,
        velocity,
        attitude,
        body_rate,
        input,
        terminal,
        _pad0,
    });
    assert_eq!(mismatch(&module, "ObjectiveParams", &right), None);
    // Two fields swapped, one left out, or the gate objective's block for the tracking twin.
    let mut swapped = right.clone();
    swapped.1.swap(1, 2);
    let mut short = right.clone();
    short.1.pop();
    short.0 -= 4;
    let gate = rust_layout!(GateProgressBlock { gates, passed });
    for wrong in [swapped, short, gate] {
        assert!(
            mismatch(&module, "ObjectiveParams", &wrong).is_some(),
            "{wrong:?}"
        );
    }
}
