//! A simulated thruster and what is said about it on the wire: its model
//! announcement and the ground truth of its injected faults (read back by
//! the scorer).

use fleetdiag_fdi::seconds_to_ns;
use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1;

use crate::scenario::{FaultShape, FaultSpec, ThrusterRun};

/// One simulated thruster of a fleet.
#[derive(Debug, Clone)]
pub struct SimThruster {
    /// Its identity.
    pub id: ThrusterId,
    /// What it does.
    pub run: ThrusterRun,
}

fn shape_to_wire(s: &FaultShape) -> (v1::FaultShape, f64, f64, f64, f64) {
    match *s {
        FaultShape::Step => (v1::FaultShape::Step, 0.0, 0.0, 0.0, 0.0),
        FaultShape::Ramp { rise_s } => (v1::FaultShape::Ramp, rise_s, 0.0, 0.0, 0.0),
        FaultShape::SmoothStep { rise_s } => (v1::FaultShape::SmoothStep, rise_s, 0.0, 0.0, 0.0),
        FaultShape::Sine { period_s } => (v1::FaultShape::Sine, 0.0, period_s, 0.0, 0.0),
        FaultShape::Intermittent { on_s, off_s } => {
            (v1::FaultShape::Intermittent, 0.0, 0.0, on_s, off_s)
        }
    }
}

/// The model announcement of one simulated thruster.
pub fn model_announcement(t: &SimThruster) -> v1::ThrusterModel {
    fleetdiag_proto::convert::model_to_wire(&t.id, &t.run.params, None)
}

/// The ground truth message of one simulated thruster.
pub fn ground_truth(t: &SimThruster) -> v1::GroundTruth {
    let epoch = t.run.epoch_ns;
    v1::GroundTruth {
        vehicle_id: t.id.vehicle.clone(),
        thruster_id: t.id.thruster.clone(),
        faults: t
            .run
            .faults
            .iter()
            .map(|f| {
                let (shape, rise_s, period_s, on_s, off_s) = shape_to_wire(&f.shape);
                v1::InjectedFault {
                    kind: fleetdiag_proto::convert::kind_to_wire(Some(f.kind)) as i32,
                    shape: shape as i32,
                    magnitude: f.magnitude,
                    start_ns: epoch + seconds_to_ns(f.start_s),
                    end_ns: f.end_s.map_or(0, |e| epoch + seconds_to_ns(e)),
                    rise_s,
                    period_s,
                    on_s,
                    off_s,
                }
            })
            .collect(),
        run_start_ns: epoch,
        run_end_ns: epoch + seconds_to_ns(t.run.duration_s),
    }
}

/// The faults of a ground truth message, in seconds from its run start.
pub fn faults_from_truth(g: &v1::GroundTruth) -> Vec<FaultSpec> {
    let to_s = |ns: i64| (ns - g.run_start_ns) as f64 * 1e-9;
    g.faults
        .iter()
        .filter_map(|f| {
            let kind =
                fleetdiag_proto::convert::kind_from_wire(v1::FaultKind::try_from(f.kind).ok()?)?;
            let shape = match v1::FaultShape::try_from(f.shape).ok()? {
                v1::FaultShape::Step => FaultShape::Step,
                v1::FaultShape::Ramp => FaultShape::Ramp { rise_s: f.rise_s },
                v1::FaultShape::SmoothStep => FaultShape::SmoothStep { rise_s: f.rise_s },
                v1::FaultShape::Sine => FaultShape::Sine {
                    period_s: f.period_s,
                },
                v1::FaultShape::Intermittent => FaultShape::Intermittent {
                    on_s: f.on_s,
                    off_s: f.off_s,
                },
                v1::FaultShape::Unspecified => return None,
            };
            Some(FaultSpec {
                kind,
                shape,
                magnitude: f.magnitude,
                start_s: to_s(f.start_ns),
                end_s: (f.end_ns != 0).then(|| to_s(f.end_ns)),
            })
        })
        .collect()
}
