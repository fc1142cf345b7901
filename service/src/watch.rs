//! `fleetdiag watch`: a consumer that prints fault events as a table, after
//! listing the thrusters that are faulty right now (a status query).

use std::io::Write;

use fleetdiag_proto::codec;
use fleetdiag_proto::v1::{self, DiagnosisState, FaultKind};

/// Header of the event table.
pub const HEADER: &str = "sample time (UTC)  vehicle        thruster   seq   transition              fault          magnitude        r1 (A)     r2 (rad/s)";

/// `HH:MM:SS.mmm` (UTC) of a time in ns since the Unix epoch.
pub fn utc_time_of_day(t_ns: i64) -> String {
    let ms = t_ns.div_euclid(1_000_000);
    let day_ms = ms.rem_euclid(86_400_000);
    format!(
        "{:02}:{:02}:{:02}.{:03}",
        day_ms / 3_600_000,
        day_ms / 60_000 % 60,
        day_ms / 1000 % 60,
        day_ms % 1000
    )
}

fn state_name(s: i32) -> &'static str {
    match DiagnosisState::try_from(s) {
        Ok(DiagnosisState::Healthy) => "healthy",
        Ok(DiagnosisState::Detected) => "detected",
        Ok(DiagnosisState::Isolated) => "isolated",
        Ok(DiagnosisState::Unisolable) => "unisolable",
        Ok(DiagnosisState::Cleared) => "cleared",
        _ => "?",
    }
}

fn kind_name(k: i32) -> &'static str {
    match FaultKind::try_from(k) {
        Ok(FaultKind::Torque) => "torque",
        Ok(FaultKind::Resistance) => "resistance",
        Ok(FaultKind::SpeedSensor) => "speed_sensor",
        _ => "-",
    }
}

/// One table row for an event.
pub fn event_row(e: &v1::FaultEvent) -> String {
    let magnitude = if e.magnitude_unit.is_empty() {
        "-".to_string()
    } else {
        format!("{:.4} {}", e.magnitude, e.magnitude_unit)
    };
    format!(
        "{:<18} {:<14} {:<10} {:<5} {:<23} {:<14} {:<16} {:>10.4} {:>12.5}",
        utc_time_of_day(e.detection_ns),
        e.vehicle_id,
        e.thruster_id,
        e.event_sequence,
        format!("{} → {}", state_name(e.from_state), state_name(e.to_state)),
        kind_name(e.kind),
        magnitude,
        e.r1_a,
        e.r2_rad_s
    )
}

/// One line for a status.
pub fn status_row(s: &v1::ThrusterStatus) -> String {
    format!(
        "{:<14} {:<10} {:<11} {:<13} M~ {:+.4} N·m  R~ {:+.5} Ω  ω~ {:+.4} rad/s  samples {}{}",
        s.vehicle_id,
        s.thruster_id,
        state_name(s.state),
        kind_name(s.kind),
        s.torque_nm,
        s.resistance_ohm,
        s.speed_bias_rad_s,
        s.samples_accepted,
        if s.stale { "  (stale)" } else { "" }
    )
}

/// Queries the current status of every thruster matching `selector`.
pub async fn query_status(
    session: &zenoh::Session,
    selector: &str,
) -> anyhow::Result<Vec<v1::ThrusterStatus>> {
    let replies = session
        .get(selector)
        .timeout(std::time::Duration::from_secs(5))
        .await
        .map_err(|e| anyhow::anyhow!("status query: {e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Ok(status) = codec::decode_status(&sample.payload().to_bytes())
        {
            out.push(status);
        }
    }
    out.sort_by(|a, b| (&a.vehicle_id, &a.thruster_id).cmp(&(&b.vehicle_id, &b.thruster_id)));
    Ok(out)
}

/// Queries the stored events of every thruster matching `selector`
/// (`diag/{v}/thruster/{t}/history`, wildcards allowed, with optional
/// `?from_ns=…;to_ns=…;after_seq=…;limit=…`), sorted by thruster and
/// sequence number.
///
/// Every event of a thruster is a reply on the same key, so the query turns
/// Zenoh's reply consolidation off (the default would keep one per key).
pub async fn query_history(
    session: &zenoh::Session,
    selector: &str,
) -> anyhow::Result<Vec<v1::FaultEvent>> {
    let replies = session
        .get(selector)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(std::time::Duration::from_secs(10))
        .await
        .map_err(|e| anyhow::anyhow!("history query {selector}: {e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => out.push(
                codec::decode_event(&sample.payload().to_bytes())
                    .map_err(|e| anyhow::anyhow!("history reply: {e}"))?,
            ),
            Err(e) => {
                return Err(anyhow::anyhow!(
                    "history query {selector} refused: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ));
            }
        }
    }
    out.sort_by(|a, b| {
        (&a.vehicle_id, &a.thruster_id, a.event_sequence).cmp(&(
            &b.vehicle_id,
            &b.thruster_id,
            b.event_sequence,
        ))
    });
    Ok(out)
}

/// Prints active faults, then every event on `key` until `stop` resolves.
pub async fn watch(
    session: &zenoh::Session,
    key: &str,
    stop: impl std::future::Future<Output = ()>,
    out: &mut (dyn Write + Send),
) -> anyhow::Result<()> {
    let subscriber = session
        .declare_subscriber(key)
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
    let statuses = query_status(session, fleetdiag_proto::keys::ALL_STATUS).await?;
    let active: Vec<_> = statuses
        .iter()
        .filter(|s| {
            matches!(
                DiagnosisState::try_from(s.state),
                Ok(DiagnosisState::Detected
                    | DiagnosisState::Isolated
                    | DiagnosisState::Unisolable)
            )
        })
        .collect();
    writeln!(
        out,
        "{} thrusters known, {} with an active fault",
        statuses.len(),
        active.len()
    )?;
    for s in active {
        writeln!(out, "  {}", status_row(s))?;
    }
    writeln!(out, "{HEADER}")?;
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            sample = subscriber.recv_async() => {
                let Ok(sample) = sample else { break };
                match codec::decode_event(&sample.payload().to_bytes()) {
                    Ok(e) => writeln!(out, "{}", event_row(&e))?,
                    Err(e) => writeln!(out, "undecodable event on {}: {e}", sample.key_expr())?,
                }
                out.flush()?;
            }
        }
    }
    Ok(())
}
