//! zenoh adapter (DESIGN §6): a queryable on `<prefix>/plan` taking a
//! protobuf `PlanRequest` and replying with a `PlanResponse`, or with an error
//! reply carrying an `ErrorReply` (same codes as HTTP); and pub/sub: a cloud
//! published on `<prefix>/cloud/<name>` is answered on
//! `<prefix>/grasps/<name>` (a `PlanResponse`, with `error` set on failure).
//!
//! Default session: peer mode, listening on `tcp/127.0.0.1:7447`, multicast
//! scouting and gossip off. `--zenoh-config FILE` replaces all of that with a
//! standard zenoh json5 file (router, TLS, access control). zenoh needs a
//! multi-thread tokio runtime.

use std::sync::Arc;

use anyhow::Context;
use prost::Message;
use tokio_util::sync::CancellationToken;
use zenoh::bytes::Encoding;

use crate::service::config::ZenohConfig;
use crate::service::{Service, ServiceError, proto};

/// Payloads larger than this are refused before decoding.
fn too_large(service: &Service, bytes: usize) -> Option<ServiceError> {
    let limit = service.settings().limits.max_message_bytes;
    (bytes > limit).then(|| {
        ServiceError::PayloadTooLarge(format!(
            "the payload has {bytes} bytes; the limit is {limit}"
        ))
    })
}

/// The zenoh session config: from the user's file, or the loopback defaults.
pub fn session_config(config: &ZenohConfig) -> anyhow::Result<zenoh::Config> {
    if let Some(file) = &config.config_file {
        return zenoh::Config::from_file(file)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("reading zenoh config {}", file.display()));
    }
    let mut session = zenoh::Config::default();
    let json = |values: &[String]| serde_json::to_string(values).expect("strings serialize");
    let settings = [
        ("mode", "\"peer\"".to_owned()),
        ("listen/endpoints", json(&config.listen)),
        ("connect/endpoints", json(&config.connect)),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("scouting/gossip/enabled", "false".to_owned()),
    ];
    for (key, value) in settings {
        session
            .insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))?;
    }
    Ok(session)
}

/// Opens the session (binding its listeners).
pub async fn open(config: &ZenohConfig) -> anyhow::Result<zenoh::Session> {
    let session_config = session_config(config)?;
    zenoh::open(session_config)
        .await
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))
}

/// Decodes, checks the size, plans.
async fn answer(service: &Service, payload: &[u8]) -> Result<proto::PlanResponse, ServiceError> {
    if let Some(error) = too_large(service, payload.len()) {
        service.metrics().count_request("zenoh", error.class().code);
        return Err(error);
    }
    let request = match proto::PlanRequest::decode(payload) {
        Ok(request) => request,
        Err(e) => {
            let error = ServiceError::invalid(format!("malformed protobuf PlanRequest: {e}"));
            service.metrics().count_request("zenoh", error.class().code);
            return Err(error);
        }
    };
    service.plan("zenoh", request, None).await
}

/// Serves the queryable and the subscriber until `shutdown`; answers in
/// flight finish before the task ends.
pub async fn serve(
    service: Arc<Service>,
    session: zenoh::Session,
    prefix: String,
    shutdown: CancellationToken,
) -> anyhow::Result<tokio::task::JoinHandle<anyhow::Result<()>>> {
    let plan_key = format!("{prefix}/plan");
    let queryable = session
        .declare_queryable(&plan_key)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let subscriber = session
        .declare_subscriber(format!("{prefix}/cloud/*"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let task = tokio::spawn(async move {
        let mut in_flight = tokio::task::JoinSet::new();
        loop {
            tokio::select! {
                () = shutdown.cancelled() => break,
                query = queryable.recv_async() => {
                    let Ok(query) = query else { break };
                    let service = service.clone();
                    in_flight.spawn(async move {
                        let payload = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                        let sent = match answer(&service, &payload).await {
                            Ok(response) => query
                                .reply(query.key_expr().clone(), response.encode_to_vec())
                                .encoding(Encoding::APPLICATION_PROTOBUF)
                                .await,
                            Err(error) => query
                                .reply_err(error.to_reply().encode_to_vec())
                                .encoding(Encoding::APPLICATION_PROTOBUF)
                                .await,
                        };
                        if let Err(e) = sent {
                            tracing::warn!(error = %e, "could not send a zenoh reply");
                        }
                    });
                }
                sample = subscriber.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let (service, session, prefix) = (service.clone(), session.clone(), prefix.clone());
                    in_flight.spawn(async move {
                        let key = sample.key_expr().as_str().to_owned();
                        let name = key.rsplit('/').next().unwrap_or_default().to_owned();
                        let payload = sample.payload().to_bytes().into_owned();
                        let response = match answer(&service, &payload).await {
                            Ok(response) => response,
                            Err(error) => proto::PlanResponse { error: Some(error.to_reply()), ..Default::default() },
                        };
                        let published = session
                            .put(format!("{prefix}/grasps/{name}"), response.encode_to_vec())
                            .encoding(Encoding::APPLICATION_PROTOBUF)
                            .await;
                        if let Err(e) = published {
                            tracing::warn!(error = %e, key, "could not publish grasps");
                        }
                    });
                }
                Some(_) = in_flight.join_next(), if !in_flight.is_empty() => {}
            }
        }
        // Stop taking new queries and clouds, then finish the accepted ones.
        drop(queryable);
        drop(subscriber);
        while in_flight.join_next().await.is_some() {}
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the zenoh session: {e}"))?;
        Ok(())
    });
    Ok(task)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_loopback_peer_without_scouting() {
        let config = session_config(&ZenohConfig::default()).unwrap();
        let get = |key: &str| config.get_json(key).unwrap();
        assert_eq!(get("mode"), "\"peer\"");
        assert!(
            get("listen/endpoints").contains("tcp/127.0.0.1:7447"),
            "{}",
            get("listen/endpoints")
        );
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
    }

    #[test]
    fn the_shipped_router_client_file_loads() {
        let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("deploy/zenoh-router-client.json5");
        let config = ZenohConfig {
            config_file: Some(file),
            ..ZenohConfig::default()
        };
        let loaded = session_config(&config).unwrap();
        assert!(
            loaded
                .get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:7448")
        );
        assert_eq!(
            loaded.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
    }
}
