//! Federation rounds over HTTP: quorum, deadline, idempotency, staleness, bad uploads.

use std::time::Duration;

use xface_protocol::model::aggregate::ReliabilityInputs;
use xface_protocol::model::envelope::{UploadEnvelope, idempotency_key};
use xface_protocol::model::params::{DuelingSpec, ParamSet};
use xface_protocol::model::{ModelMeta, QuantModel, decode_params};
use xface_protocol::wire::MODEL_VERSION_HEADER;

use crate::harness::{Fixture, TestApp, token};

pub fn params(value: f32) -> ParamSet {
    let arch = DuelingSpec {
        input: 6,
        trunk: vec![8],
        value_hidden: vec![],
        advantage_hidden: vec![],
        actions: 5,
    }
    .architecture();
    let values = arch.tensors.iter().map(|t| vec![value; t.len()]).collect();
    ParamSet::new(arch, values).unwrap()
}

pub fn model_bytes(p: &ParamSet, version: u64) -> Vec<u8> {
    QuantModel::f32(
        p,
        ModelMeta {
            model_version: version,
            ..ModelMeta::default()
        },
    )
    .unwrap()
    .to_bytes()
    .unwrap()
}

pub fn envelope(agent: u32, round: u64, base: u64, p: &ParamSet) -> Vec<u8> {
    UploadEnvelope {
        agent_id: agent,
        round,
        base_model_version: base,
        steps_since_sync: 1000,
        reliability: ReliabilityInputs {
            comm_success_rate: 1.0,
            battery: 1.0,
            recent_return: 1.0,
        },
        idempotency_key: idempotency_key(agent, round, base),
        model: model_bytes(p, base),
    }
    .to_bytes()
    .unwrap()
}

pub async fn upload(app: &TestApp, as_agent: u32, body: Vec<u8>) -> (u16, serde_json::Value) {
    let r = app
        .http
        .post(app.url("/v1/model"))
        .bearer_auth(token(as_agent))
        .header("content-type", "application/octet-stream")
        .body(body)
        .send()
        .await
        .unwrap();
    let s = r.status().as_u16();
    (s, r.json().await.unwrap_or_default())
}

pub async fn global(app: &TestApp) -> (u64, ParamSet) {
    let r = app
        .http
        .get(app.url("/v1/model"))
        .bearer_auth(token(1))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let v: u64 = r.headers()[MODEL_VERSION_HEADER]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    let bytes = r.bytes().await.unwrap();
    (v, decode_params(&bytes, None).unwrap())
}

fn with_model(fx: &Fixture) -> xface_core::settings::Settings {
    std::fs::write(fx.path("init.xfm"), model_bytes(&params(1.0), 0)).unwrap();
    let mut s = fx.settings();
    s.model = Some(fx.path("init.xfm"));
    s
}

#[tokio::test]
async fn round_closes_on_quorum_of_active_agents() {
    let fx = Fixture::new();
    let app = TestApp::spawn(with_model(&fx)).await;
    assert_eq!(global(&app).await.0, 0);
    app.join(1).await;
    app.join(2).await;
    let (s, v) = upload(&app, 1, envelope(1, 0, 0, &params(1.2))).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["round_closed"], false);
    // Same (agent, round) again: accepted once.
    let (s, v) = upload(&app, 1, envelope(1, 0, 0, &params(1.2))).await;
    assert_eq!((s, v["duplicate"].as_bool()), (200, Some(true)));
    let (s, v) = upload(&app, 2, envelope(2, 0, 0, &params(1.4))).await;
    assert_eq!(s, 200, "{v}");
    assert_eq!(v["round_closed"], true);
    assert_eq!(v["model_version"], 1);
    let (version, p) = global(&app).await;
    assert_eq!(version, 1);
    // Equal reliability: the plain mean.
    assert!(
        p.flat().all(|x| (x - 1.3).abs() < 1e-5),
        "{:?}",
        p.values[0][0]
    );
    let status = app.get_json("/status").await;
    assert_eq!(
        (status["rounds"].as_u64(), status["model_version"].as_u64()),
        (Some(1), Some(1))
    );
    // A retry of a closed round's upload is still a duplicate, not an error.
    let (s, v) = upload(&app, 2, envelope(2, 0, 0, &params(1.4))).await;
    assert_eq!((s, v["duplicate"].as_bool()), (200, Some(true)));
    app.stop().await;
}

#[tokio::test]
async fn round_closes_on_deadline_when_an_agent_is_silent() {
    let fx = Fixture::new();
    let mut s = with_model(&fx);
    s.round_deadline_s = 0.3;
    let app = TestApp::spawn(s).await;
    app.join(1).await;
    app.join(2).await;
    let (s, v) = upload(&app, 1, envelope(1, 0, 0, &params(2.0))).await;
    assert_eq!((s, v["round_closed"].as_bool()), (200, Some(false)));
    let mut version = 0;
    for _ in 0..30 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        version = global(&app).await.0;
        if version == 1 {
            break;
        }
    }
    assert_eq!(version, 1, "round never closed on its deadline");
    app.stop().await;
}

#[tokio::test]
async fn bad_uploads_are_refused() {
    let fx = Fixture::new();
    let app = TestApp::spawn(with_model(&fx)).await;
    app.join(1).await;
    app.join(2).await;
    // Garbage, wrong agent, future round, wrong shape, non-finite.
    assert_eq!(upload(&app, 1, b"not an envelope".to_vec()).await.0, 422);
    assert_eq!(
        upload(&app, 1, envelope(2, 0, 0, &params(1.0))).await.0,
        403
    );
    assert_eq!(
        upload(&app, 1, envelope(1, 5, 0, &params(1.0))).await.0,
        409
    );
    let other = ParamSet::zeros(
        DuelingSpec {
            input: 3,
            trunk: vec![2],
            value_hidden: vec![],
            advantage_hidden: vec![],
            actions: 5,
        }
        .architecture(),
    );
    assert_eq!(upload(&app, 1, envelope(1, 0, 0, &other)).await.0, 422);
    let mut nan = params(1.0);
    nan.values[0][0] = f32::NAN;
    let model = QuantModel::f32(&nan, ModelMeta::default()).map(|m| m.to_bytes());
    if let Ok(Ok(bytes)) = model {
        let env = UploadEnvelope {
            agent_id: 1,
            round: 0,
            base_model_version: 0,
            steps_since_sync: 1,
            reliability: ReliabilityInputs {
                comm_success_rate: 1.0,
                battery: 1.0,
                recent_return: 0.0,
            },
            idempotency_key: 99,
            model: bytes,
        };
        assert_eq!(upload(&app, 1, env.to_bytes().unwrap()).await.0, 422);
    }
    let metrics = app.get_text("/metrics").await;
    assert!(
        metrics.contains("xface_upload_rejections_total{reason=\"future_round\"}"),
        "{metrics}"
    );
    // No round moved.
    assert_eq!(global(&app).await.0, 0);
    app.stop().await;
}

#[tokio::test]
async fn stale_uploads_follow_the_rule() {
    let fx = Fixture::new();
    let mut s = with_model(&fx);
    s.quorum = Some(1);
    s.max_staleness = 1;
    let app = TestApp::spawn(s).await;
    app.join(1).await;
    app.join(2).await;
    // quorum 1: each upload closes a round.
    for round in 0..3u64 {
        let (s, v) = upload(&app, 1, envelope(1, round, round, &params(1.0))).await;
        assert_eq!((s, v["round_closed"].as_bool()), (200, Some(true)), "{v}");
    }
    assert_eq!(global(&app).await.0, 3);
    // Agent 2 trained from version 2: one behind, accepted into round 3.
    let (s, v) = upload(&app, 2, envelope(2, 2, 2, &params(1.0))).await;
    assert_eq!((s, v["round"].as_u64()), (200, Some(3)), "{v}");
    // From version 1: two behind, refused.
    assert_eq!(
        upload(&app, 2, envelope(2, 1, 1, &params(1.0))).await.0,
        409
    );
    app.stop().await;
}
