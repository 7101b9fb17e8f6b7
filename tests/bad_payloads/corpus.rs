//! The corpus against a running daemon: every payload as a get and as a put, refused with a
//! `reply_err` and two `rejected` events and changing nothing, or (for the rules that may leave
//! it valid) applied and undone.

use std::collections::BTreeMap;
use std::future::IntoFuture;
use std::time::{Duration, Instant};

use crate::common_daemon::{detail_code, python, until, within, Rig, PATIENCE};
use crate::payloads::corpus;
use crate::{put, Collected};
use particled::daemon::bus::msgpack;
use particled::daemon::config::Settings;
use particled::protocol::{self, ControlCmd, Event, EventKind, ForceCmd, ParamCmd, Snapshot};
use serde_json::json;
use zenoh::Session;

/// A get with `payload`: `Ok` for a reply, the `Error` of a `reply_err`, or `None` if nothing
/// came within a second (a command that runs on, such as a far-off `run_until`).
async fn ask_case(
    session: &Session,
    key: &str,
    payload: Option<Vec<u8>>,
) -> Option<Result<(), protocol::Error>> {
    let mut get = session.get(key).timeout(Duration::from_secs(1));
    if let Some(payload) = payload {
        get = get.payload(payload).encoding(msgpack());
    }
    let replies = within("get", get.into_future()).await.expect("get is sent");
    let reply = within("reply", replies.recv_async()).await.ok()?;
    match reply.result() {
        Ok(_) => Some(Ok(())),
        Err(e) => {
            let bytes = e.payload().to_bytes();
            // Zenoh's own answer to a query that timed out.
            if &bytes[..] == b"Timeout" {
                return None;
            }
            Some(Err(
                protocol::decode(&bytes).expect("a reply_err carries an Error")
            ))
        }
    }
}

/// The rules whose payloads may still be valid commands; every other payload must be refused.
const MAY_STAY_VALID: [&str; 2] = ["one byte changed", "field of another type, or missing"];

/// Puts the run back to `baseline` (taken paused at tick 0): parameters, client forces, state.
async fn restore(rig: &Rig, baseline: &Snapshot) {
    rig.control(ControlCmd::Pause {}).await.expect("pause");
    rig.param(&ParamCmd::Set {
        values: baseline.params.clone(),
    })
    .await
    .expect("the baseline parameters are valid");
    rig.force(&ForceCmd::Clear { id: None })
        .await
        .expect("clear");
    for f in &baseline.forces {
        rig.force(f).await.expect("a baseline force");
    }
    rig.control(ControlCmd::Reset {}).await.expect("reset");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_corpus_of_bad_payloads_is_refused_and_changes_nothing() {
    let mut settings = Settings::default();
    // Every refusal with its own event: the cases follow each other faster than the default
    // burst of refusals per key and code in a window, past which they would only be counted
    // (that bound has its own test below).
    settings.commands.rejection_burst = u32::MAX;
    let limit = settings.commands.max_payload_bytes;
    let rig = Rig::start_with(settings, true).await;
    let (events, _events_sub) = Collected::subscribe(&rig.client, rig.keys.events()).await;
    rig.force(&ForceCmd::Set {
        id: "a".into(),
        particles: vec![0],
        force: [0.0, 2.0, 0.0],
        client: None,
    })
    .await
    .expect("a force to disturb");
    let baseline = rig.snapshot().await;
    assert_eq!(baseline.tick, 0);

    let (force, param, control) = (
        rig.keys.force().to_string(),
        rig.keys.param().to_string(),
        rig.keys.control().to_string(),
    );
    let cases = corpus(&force, &param, &control, limit);
    let started = Instant::now();
    let (mut refused, mut valid) = (0usize, Vec::new());
    let mut codes: BTreeMap<&'static str, usize> = BTreeMap::new();
    // Per rule: tried, refused cleanly, still valid.
    let mut rules: Vec<(&'static str, [usize; 3])> = Vec::new();
    events.take();
    for (i, case) in cases.iter().enumerate() {
        let payload = (!case.payload.is_empty()).then(|| case.payload.clone());
        let reply = ask_case(&rig.client, &case.key, payload).await;
        put(&rig.client, &case.key, case.payload.clone()).await;
        // A command of its own, whose echo marks the end of this case's events: commands on
        // the bus reach the queue in the order sent.
        let marker = json!({"op": "clear", "id": format!("marker-{i}")});
        put(&rig.client, &force, python(marker.clone())).await;
        let window = events.until(&marker).await;

        let tally = match rules.iter().position(|(r, _)| *r == case.rule) {
            Some(i) => &mut rules[i].1,
            None => {
                rules.push((case.rule, [0; 3]));
                &mut rules.last_mut().expect("just pushed").1
            }
        };
        tally[0] += 1;
        let rejected: Vec<&Event> = window
            .iter()
            .filter(|e| e.kind == EventKind::Rejected)
            .collect();
        let cleanly = match &reply {
            Some(Err(e)) => {
                assert!(!e.message.is_empty(), "{}", case.what);
                *codes.entry(e.code.as_str()).or_default() += 1;
                rejected.len() == 2 && window.len() == 2
            }
            Some(Ok(())) | None => false,
        };
        for e in &rejected {
            assert_eq!(e.key.as_deref(), Some(case.key.as_str()), "{}", case.what);
            let code = detail_code(e).unwrap_or_default();
            assert!(
                [
                    "bad_request",
                    "not_found",
                    "out_of_range",
                    "incorrect_state",
                    "unsupported",
                    "internal"
                ]
                .contains(&code),
                "{}: {e:?}",
                case.what
            );
            assert!(!e.reason.clone().unwrap_or_default().is_empty());
        }
        if cleanly {
            refused += 1;
            tally[1] += 1;
            if let Some(Err(e)) = &reply {
                let put_code = rejected.iter().filter_map(|ev| detail_code(ev));
                assert!(
                    put_code.clone().any(|c| c == e.code.as_str()),
                    "{}: get refused with {}, events {window:?}",
                    case.what,
                    e.code
                );
            }
            // Nothing changed: not the state, the parameters, or the forces.
            let now = rig.snapshot().await;
            assert_eq!(now, baseline, "{} changed the run", case.what);
        } else {
            // Still a command (a changed byte that kept it valid, or a param get that is
            // only valid as a query): it was applied, answered, or is still running (a
            // run_until whose time a changed byte put far away), and is undone here.
            let kinds: Vec<EventKind> = window.iter().map(|e| e.kind).collect();
            assert!(
                MAY_STAY_VALID.contains(&case.rule),
                "{} ({}) was not refused: {reply:?}, events {kinds:?}",
                case.what,
                case.rule
            );
            tally[2] += 1;
            let took_effect = window.iter().any(|e| e.kind != EventKind::Rejected);
            assert!(
                matches!(reply, Some(Ok(())) | None) || took_effect,
                "{}: refused as a get, yet the events were {kinds:?}",
                case.what
            );
            valid.push(format!("{} ({kinds:?})", case.what));
            restore(&rig, &baseline).await;
            let marker = json!({"op": "clear", "id": format!("restored-{i}")});
            put(&rig.client, &force, python(marker.clone())).await;
            events.until(&marker).await;
            let now = rig.snapshot().await;
            assert_eq!(now, baseline, "restoring after {}", case.what);
        }
    }
    let elapsed = started.elapsed();
    eprintln!(
        "{} payloads, each as a get and as a put, in {elapsed:.1?}: {refused} refused cleanly \
         (reply_err and two rejected events), {} still valid commands (applied, then undone)",
        cases.len(),
        valid.len()
    );
    eprintln!(
        "{:>36} {:>6} {:>8} {:>12}",
        "rule", "tried", "refused", "still valid"
    );
    for (rule, [tried, refused, valid]) in &rules {
        eprintln!("{rule:>36} {tried:>6} {refused:>8} {valid:>12}");
    }
    eprintln!("get refusals by code: {codes:?}");
    for v in valid.iter().filter(|v| !v.contains("flipped")) {
        eprintln!("  still valid: {v}");
    }
    assert_eq!(refused + valid.len(), cases.len());

    // Afterwards: exactly the run it was, which still answers and steps.
    let after = rig.snapshot().await;
    assert_eq!(after, baseline);
    let info = rig.info().await;
    assert_eq!(info.name, rig.daemon.name());
    let done = rig
        .control(ControlCmd::Step { n: 10 })
        .await
        .expect("it steps");
    assert_eq!(done.tick, 10);
    rig.control(ControlCmd::Resume {}).await.expect("resume");
    until("it runs: a tick past 10", PATIENCE, || async {
        (rig.snapshot().await.tick > 10).then_some(())
    })
    .await;
    rig.shutdown().await;
}
