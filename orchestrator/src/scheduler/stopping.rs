//! Adaptive stopping on the write side: after a report batch (and once at launch), every open
//! cell of a sweep whose `episodes` is a [`StoppingRule`] is looked at again
//! ([`StoppingRule::look`]), in the batch's transaction, and a cell a look settles is marked
//! stopped in `sweep_cells` (`stopped_n`, `stop_reason`, `stop_detail`), so the next claim no
//! longer hands out its jobs for that sweep.
//!
//! A fault-free cell's new episodes also reopen the looks of its faulted siblings, which compare
//! with it; fault-free cells are looked at first in a pass, so a twin's stop is seen by its
//! siblings in the same pass.

use std::collections::HashMap;

use faultgrid_schemas::sweep::{MAX_EPISODES, StoppingRule, Twin};
use sqlx::{Sqlite, Transaction};

use super::sql;
use crate::error::{Error, Result};

/// Cells per look pass at launch: bounds the JSON array a query binds.
pub(super) const CELLS_PER_PASS: usize = 500;

/// Looks at the open memberships of `cells` (and of their faulted siblings) in adaptive sweeps;
/// returns how many cells it stopped.
pub(super) async fn look_at(tx: &mut Transaction<'_, Sqlite>, cells: &[i64]) -> Result<u64> {
    let mut stopped = 0;
    for chunk in cells.chunks(CELLS_PER_PASS) {
        stopped += look_at_chunk(tx, chunk).await?;
    }
    Ok(stopped)
}

/// One open membership to look at (`stopping_members.sql`).
type Member = (i64, i64, String, i64, Option<i64>);

async fn look_at_chunk(tx: &mut Transaction<'_, Sqlite>, cells: &[i64]) -> Result<u64> {
    let pks = serde_json::to_string(cells).expect("BUG: ids serialise");
    let members: Vec<Member> = sqlx::query_as(sql!("stopping_members"))
        .bind(&pks)
        .fetch_all(&mut **tx)
        .await?;
    let mut rules: HashMap<String, StoppingRule> = HashMap::new();
    let mut prefixes: HashMap<i64, Vec<bool>> = HashMap::new();
    let mut stopped = 0;
    for (sweep, cell, rule_json, looked, twin) in members {
        let rule = match rules.get(&rule_json) {
            Some(r) => *r,
            None => {
                let r: StoppingRule = serde_json::from_str(&rule_json).map_err(|e| {
                    Error::Corrupt(format!("sweep {sweep}'s stopping rule {rule_json}: {e}"))
                })?;
                rules.insert(rule_json.clone(), r);
                r
            }
        };
        let outcomes = prefix(tx, &mut prefixes, cell, rule.max).await?;
        let twin_prefix = match twin {
            Some(t) if rule.versus_fault_free.is_some() => {
                let (stopped_n,): (Option<i64>,) = sqlx::query_as(sql!("stopping_twin"))
                    .bind(sweep)
                    .bind(t)
                    .fetch_one(&mut **tx)
                    .await?;
                let mut o = prefix(tx, &mut prefixes, t, rule.max).await?;
                if let Some(n) = stopped_n {
                    o.truncate(n as usize);
                }
                Some((o, stopped_n.is_some()))
            }
            _ => None,
        };
        let looks = rule.look(
            &outcomes,
            twin_prefix.as_ref().map(|(o, s)| Twin {
                outcomes: o,
                stopped: *s,
            }),
            looked.max(0) as u32,
        );
        if i64::from(looks.looked) == looked && looks.stop.is_none() {
            continue;
        }
        let detail = looks
            .stop
            .map(|s| serde_json::to_string(&s).expect("BUG: a Stop serialises"));
        sqlx::query(sql!("stopping_look"))
            .bind(sweep)
            .bind(cell)
            .bind(looks.looked)
            .bind(looks.stop.map(|s| s.n))
            .bind(looks.stop.map(|s| s.reason.as_str()))
            .bind(detail)
            .execute(&mut **tx)
            .await?;
        if let Some(stop) = looks.stop {
            stopped += 1;
            tracing::debug!(
                sweep,
                cell,
                n = stop.n,
                reason = stop.reason.as_str(),
                "cell stopped"
            );
        }
    }
    Ok(stopped)
}

/// Cell `cell`'s unbroken recorded prefix from episode 0, at most `max` long, read once per
/// pass.
async fn prefix(
    tx: &mut Transaction<'_, Sqlite>,
    cache: &mut HashMap<i64, Vec<bool>>,
    cell: i64,
    max: u32,
) -> Result<Vec<bool>> {
    if let std::collections::hash_map::Entry::Vacant(slot) = cache.entry(cell) {
        let rows: Vec<(i64, bool)> = sqlx::query_as(sql!("stopping_prefix"))
            .bind(cell)
            .bind(i64::from(MAX_EPISODES))
            .fetch_all(&mut **tx)
            .await?;
        slot.insert(
            rows.iter()
                .enumerate()
                .take_while(|(i, (episode, _))| *episode == *i as i64)
                .map(|(_, &(_, success))| success)
                .collect(),
        );
    }
    let all = &cache[&cell];
    Ok(all[..all.len().min(max as usize)].to_vec())
}
