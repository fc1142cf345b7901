//! The rows one block adds to commissioning's fits (`Learner::add`).

use super::{BlockMeans, LearnerDesign};

/// One block's rows of the commissioning fits: instruments, regressors and
/// innovation of the electrical (17) and mechanical (18) fits (None where
/// the block's innovation was not counted), with the middle block's
/// acceleration, rad/s², and load parts.
pub(super) struct BlockRows {
    pub(super) electrical: Option<([f64; 3], [f64; 3], f64)>,
    pub(super) mechanical: Option<([f64; 5], [f64; 5], f64)>,
    pub(super) acceleration: f64,
    pub(super) load: [f64; 2],
}

/// The rows of the middle of four contiguous blocks (oldest first), whose
/// neighbours' centres are `span` and `back` apart, s (`Learner::add`).
pub(super) fn block_rows(
    d: &LearnerDesign<'_>,
    [oldest, older, middle, block]: [&BlockMeans; 4],
    span: f64,
    back: f64,
) -> BlockRows {
    let a = (block.speed - older.speed) / span;
    // Its instrument skips the block before: that block's last sample
    // starts the middle block's first interval, so its speed noise is
    // in both a and the innovation (at one sample per block, J's fit
    // was that shared noise: ε ≈ −0.9 on a steady input).
    let a_z = (block.speed - oldest.speed) / (span + back);
    let p = d.params;
    // Instruments for the middle block's own means of speed and
    // current (`instrumental`): those of the block two before. Not the
    // one before: its last sample starts the middle block's first
    // interval, whose innovation carries that sample's speed noise
    // (over h, on model (18)). Not the next one: its data may be a
    // fault's first, which a change cut leaves out.
    let (speed_z, current_z) = (oldest.speed, oldest.current);
    let load = p.load_torque_parts(middle.speed, middle.eta);
    let load_z = p.load_torque_parts(speed_z, middle.eta);
    let input_path = if d.fit_input_path {
        middle.input_path
    } else {
        [0.0; 2]
    };
    let electrical_x = |current: f64, speed: f64| {
        let r = d.r17;
        [r * (-current / p.lm), r * (-speed / p.lm), input_path[0]]
    };
    let mechanical_x = |a: f64, [fixed, advance]: [f64; 2], current: f64| {
        let r = d.r18;
        [
            r * -a,
            r * (-fixed / p.j),
            r * (-advance / p.j),
            r * (current / p.j),
            input_path[1],
        ]
    };
    let electrical = middle.fresh[0].then(|| {
        let x = electrical_x(middle.current, middle.speed);
        (electrical_x(current_z, speed_z), x, middle.innovation[0])
    });
    let mechanical = middle.fresh[1].then(|| {
        let x = mechanical_x(a, load, middle.current);
        (
            mechanical_x(a_z, load_z, current_z),
            x,
            middle.innovation[1],
        )
    });
    BlockRows {
        electrical,
        mechanical,
        acceleration: a,
        load,
    }
}
