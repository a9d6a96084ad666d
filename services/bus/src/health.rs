//! One health shape for every node: `crt.v1.NodeHealth`, the reply to a query on
//! `robot/health/<node>`.
//!
//! A node builds what only it knows (its counters, components, latencies and settings) and this
//! module does the rest once for every Rust node: [`HealthQueryable`] declares the queryable on
//! [`keys::health`], stamps every reply with the node's identity (name, program, pid, start
//! time), encodes it and sends it; a reply that cannot be sent is logged and counted, never a
//! panic. [`counters`] turns a subscriber's [`StatsSnapshot`] into the wire's
//! [`MessageCounters`]. Readers use [`read`] (one node) or [`parse`] on each reply of a
//! [`query::ask_all`] on [`keys::HEALTH_ALL`] (every node). The Python twin is
//! `crt_bridge.bus.health`.
//!
//! Two ways to serve, because nodes differ in who owns the state a report is made of:
//! [`HealthQueryable::serve`] answers from a task of its own, calling a closure over shared
//! (`Arc`'d, atomic) state, for a node whose loop may be busy for long (crt-node's inference);
//! [`HealthQueryable::recv`] + [`HealthQueryable::answer`] let a node answer from its own
//! `select!` loop, reading state that loop owns (corrupt-node's engine).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Result;
use prost::Message;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};

use crate::keys;
use crate::query::{self, Reply, Unanswered};
use crate::subscriber::StatsSnapshot;
use crate::validate::{Limits, Rejection, WireMessage};
pub use crate::wire::pb::{Component, LatencySummary, MessageCounters, NodeHealth};

/// Largest health reply a reader accepts. A report is a few hundred bytes; the cap only keeps a
/// hostile "node" from making a reader allocate without bound.
pub const MAX_HEALTH_BYTES: usize = 1 << 20;

/// A subscriber's counts plus what the node published (`out`) and what it accepted but could
/// not process as asked (`failed`).
pub fn counters(stats: &StatsSnapshot, out: u64, failed: u64) -> MessageCounters {
    MessageCounters {
        arrived: stats.arrived,
        accepted: stats.accepted,
        rejected: stats.rejected,
        rejected_by_kind: stats
            .rejected_by_kind
            .iter()
            .map(|(kind, count)| ((*kind).to_owned(), *count))
            .collect(),
        dropped: stats.dropped,
        out,
        failed,
    }
}

/// The health queryable of one node.
pub struct HealthQueryable {
    key: String,
    /// The fields every reply is stamped with; the rest of it is empty.
    identity: NodeHealth,
    /// Zenoh's default handler: a bounded FIFO, so a flood of queries waits in Zenoh rather
    /// than growing a queue here.
    queryable: Queryable<FifoChannelHandler<Query>>,
    reply_errors: AtomicU64,
}

/// The session closed under a health queryable.
#[derive(Debug, thiserror::Error)]
#[error("health queryable {key} closed: {reason}")]
pub struct Closed {
    pub key: String,
    pub reason: String,
}

impl HealthQueryable {
    /// Declares `robot/health/<node>` on `session`. `program` is what runs ("crt-node"),
    /// `started_unix_ns` when the node started (the wire's clock, [`crate::wire::now_unix_ns`]).
    pub async fn declare(
        session: &zenoh::Session,
        node: &str,
        program: &str,
        started_unix_ns: u64,
    ) -> Result<Self> {
        let key = keys::health(node);
        let queryable = session
            .declare_queryable(key.clone())
            .await
            .map_err(|err| anyhow::anyhow!("cannot declare {key}: {err}"))?;
        Ok(Self {
            key,
            identity: NodeHealth {
                node: node.to_owned(),
                program: program.to_owned(),
                pid: std::process::id(),
                started_unix_ns,
                ..NodeHealth::default()
            },
            queryable,
            reply_errors: AtomicU64::new(0),
        })
    }

    pub fn key(&self) -> &str {
        &self.key
    }

    /// Health replies that could not be sent (the asker gone, the session closing).
    pub fn reply_errors(&self) -> u64 {
        self.reply_errors.load(Ordering::Relaxed)
    }

    /// The next query; an error only once the session is closed. For a node that answers from
    /// its own loop: `query = health.recv() => health.answer(&query?, self.report()).await`.
    pub async fn recv(&self) -> Result<Query, Closed> {
        self.queryable.recv_async().await.map_err(|err| Closed {
            key: self.key.clone(),
            reason: err.to_string(),
        })
    }

    /// Answers `query` with `health`, stamped with this node's identity. A query's payload is
    /// ignored: health is read-only, so there is nothing a payload could ask for.
    pub async fn answer(&self, query: &Query, health: NodeHealth) {
        let health = self.stamp(health);
        // Replied on the node's own key, not the query's: an asker of `robot/health/**` learns
        // from the key which node answered.
        if let Err(err) = query.reply(self.key.clone(), health.encode_to_vec()).await {
            let errors = self.reply_errors.fetch_add(1, Ordering::Relaxed) + 1;
            tracing::warn!(key = %self.key, errors, "cannot answer a health query: {err}");
        }
    }

    /// `health` with this node's name, program, pid and start time, and the setting `build`
    /// (`debug` or `release`, so a measured number says which build made it): what a query
    /// would get (for a node's last report in its log, say).
    pub fn stamp(&self, mut health: NodeHealth) -> NodeHealth {
        health.node.clone_from(&self.identity.node);
        health.program.clone_from(&self.identity.program);
        health.pid = self.identity.pid;
        health.started_unix_ns = self.identity.started_unix_ns;
        health
            .settings
            .insert("build".to_owned(), BUILD_PROFILE.to_owned());
        health
    }

    /// Answers every query from a task of its own with what `report` returns, until the
    /// returned server is dropped or the session closes.
    pub fn serve<F>(self, report: F) -> HealthServer
    where
        F: Fn() -> NodeHealth + Send + Sync + 'static,
    {
        let queryable = Arc::new(self);
        let serving = queryable.clone();
        let task = tokio::spawn(async move {
            loop {
                match serving.recv().await {
                    Ok(query) => serving.answer(&query, report()).await,
                    Err(closed) => {
                        tracing::debug!("{closed}");
                        return;
                    }
                }
            }
        });
        HealthServer { queryable, task }
    }
}

/// A health queryable answered by its own task; dropping this stops it.
pub struct HealthServer {
    queryable: Arc<HealthQueryable>,
    task: tokio::task::JoinHandle<()>,
}

impl HealthServer {
    pub fn key(&self) -> &str {
        self.queryable.key()
    }

    /// Health replies that could not be sent.
    pub fn reply_errors(&self) -> u64 {
        self.queryable.reply_errors()
    }

    /// See [`HealthQueryable::stamp`].
    pub fn stamp(&self, health: NodeHealth) -> NodeHealth {
        self.queryable.stamp(health)
    }
}

impl Drop for HealthServer {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl WireMessage for NodeHealth {
    /// Nothing beyond the size cap: every field is a count or a text, and a reader only prints
    /// or compares them.
    fn validate(&self, _limits: &Limits) -> Result<(), Rejection> {
        Ok(())
    }
}

/// Why a node's health could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error(transparent)]
    Unanswered(#[from] Unanswered),
    #[error("{key} answered with an error: {reason}")]
    Refused { key: String, reason: String },
    #[error("{key}'s reply is not a crt.v1.NodeHealth: {rejection}")]
    Invalid { key: String, rejection: Rejection },
    #[error("awaited {awaited} from {node} for {patience:?}; last health: {last:?}")]
    NotYet {
        node: String,
        awaited: String,
        patience: Duration,
        last: Box<NodeHealth>,
    },
}

/// Decodes one reply to a health query (size-capped at [`MAX_HEALTH_BYTES`] before parsing).
pub fn parse(reply: &Reply) -> Result<NodeHealth, ReadError> {
    let bytes = reply.answer.as_ref().map_err(|reason| ReadError::Refused {
        key: reply.key.clone(),
        reason: reason.clone(),
    })?;
    let limits = Limits {
        max_payload_bytes: MAX_HEALTH_BYTES,
        ..Limits::default()
    };
    NodeHealth::decode_checked(bytes, &limits).map_err(|rejection| ReadError::Invalid {
        key: reply.key.clone(),
        rejection,
    })
}

/// The health of the node called `node`, asked until its queryable is reachable or `patience`
/// runs out (see [`query::ask`]).
pub async fn read(
    session: &zenoh::Session,
    node: &str,
    patience: Duration,
) -> Result<NodeHealth, ReadError> {
    let key = keys::health(node);
    let answer = query::ask(session, &key, None, patience).await?;
    parse(&Reply { key, answer })
}

/// Asks for the node's health until `settled` holds for a report, and returns that report; a
/// [`ReadError::NotYet`] after `patience` names what was awaited and carries the last report.
/// For whoever waits on a node's progress (a test, an orchestrator), instead of sleeping.
pub async fn read_until(
    session: &zenoh::Session,
    node: &str,
    patience: Duration,
    awaited: &str,
    settled: impl Fn(&NodeHealth) -> bool,
) -> Result<NodeHealth, ReadError> {
    let deadline = tokio::time::Instant::now() + patience;
    loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        let health = read(session, node, left.max(Duration::from_millis(100))).await?;
        if settled(&health) {
            return Ok(health);
        }
        if tokio::time::Instant::now() >= deadline {
            return Err(ReadError::NotYet {
                node: node.to_owned(),
                awaited: awaited.to_owned(),
                patience,
                last: Box::new(health),
            });
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A report's message counters (all zero in a report that has none).
pub fn messages(health: &NodeHealth) -> MessageCounters {
    health.messages.clone().unwrap_or_default()
}

/// The cargo profile this node was compiled with, as its health reports it.
pub const BUILD_PROFILE: &str = if cfg!(debug_assertions) {
    "debug"
} else {
    "release"
};

/// One of a report's settings, `None` when it has no such setting.
pub fn setting<'a>(health: &'a NodeHealth, name: &str) -> Option<&'a str> {
    health.settings.get(name).map(String::as_str)
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::wire::now_unix_ns;

    const PATIENCE: Duration = Duration::from_secs(20);

    #[test]
    fn counters_carry_every_subscriber_count_and_the_node_s_own() {
        let snapshot = StatsSnapshot {
            arrived: 9,
            accepted: 5,
            dropped: 1,
            rejected: 3,
            rejected_by_kind: BTreeMap::from([("malformed", 2), ("size_mismatch", 1)]),
        };
        assert_eq!(
            counters(&snapshot, 4, 1),
            MessageCounters {
                arrived: 9,
                accepted: 5,
                rejected: 3,
                rejected_by_kind: [("malformed".to_owned(), 2), ("size_mismatch".to_owned(), 1)]
                    .into(),
                dropped: 1,
                out: 4,
                failed: 1,
            }
        );
    }

    #[test]
    fn a_reply_that_is_not_health_is_a_typed_error() {
        let garbage = Reply {
            key: "robot/health/x".into(),
            answer: Ok(b"\xff\xff\xff".to_vec()),
        };
        assert!(matches!(
            parse(&garbage),
            Err(ReadError::Invalid {
                rejection: Rejection::Malformed(_),
                ..
            })
        ));
        let huge = Reply {
            key: "robot/health/x".into(),
            answer: Ok(vec![0; MAX_HEALTH_BYTES + 1]),
        };
        assert!(matches!(
            parse(&huge),
            Err(ReadError::Invalid {
                rejection: Rejection::PayloadTooLarge { .. },
                ..
            })
        ));
        let refused = Reply {
            key: "robot/health/x".into(),
            answer: Err("no".into()),
        };
        assert_eq!(
            parse(&refused).unwrap_err().to_string(),
            "robot/health/x answered with an error: no"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_served_report_comes_back_stamped_with_the_node_s_identity() {
        let (asker, node) = crate::test_sessions::two().await;
        let started = now_unix_ns();
        let served = Arc::new(AtomicU64::new(0));
        let count = served.clone();
        let server = HealthQueryable::declare(&node, "test-node", "test-program", started)
            .await
            .unwrap()
            .serve(move || NodeHealth {
                // Whatever the report says, the identity is the queryable's.
                node: "impostor".into(),
                inputs: vec!["test/in".into()],
                settings: [(
                    "answers".to_owned(),
                    count.fetch_add(1, Ordering::Relaxed).to_string(),
                )]
                .into(),
                ..NodeHealth::default()
            });
        assert_eq!(server.key(), "robot/health/test-node");

        let health = read(&asker, "test-node", PATIENCE).await.unwrap();
        assert_eq!(health.node, "test-node");
        assert_eq!(health.program, "test-program");
        assert_eq!(health.pid, std::process::id());
        assert_eq!(health.started_unix_ns, started);
        assert_eq!(health.inputs, ["test/in"]);
        // The build is stamped on, not left to the node.
        let expected = if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        };
        assert_eq!(health.settings["build"], expected);
        // Each query gets a fresh report.
        let again = read(&asker, "test-node", PATIENCE).await.unwrap();
        assert_ne!(again.settings["answers"], health.settings["answers"]);

        // Asked through the wildcard, the reply names the node's own key.
        let replies = query::ask_all(&asker, keys::HEALTH_ALL, None, PATIENCE)
            .await
            .unwrap();
        let keys: Vec<&str> = replies.iter().map(|reply| reply.key.as_str()).collect();
        assert_eq!(keys, ["robot/health/test-node"]);
        assert_eq!(parse(&replies[0]).unwrap().node, "test-node");
        assert_eq!(server.reply_errors(), 0);
        drop(server);
        drop(node);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_node_can_answer_from_its_own_loop() {
        let (asker, node) = crate::test_sessions::two().await;
        let health = HealthQueryable::declare(&node, "looping", "test-program", 7)
            .await
            .unwrap();
        let serving = tokio::spawn(async move {
            let query = health.recv().await.unwrap();
            health
                .answer(
                    &query,
                    NodeHealth {
                        outputs: vec!["test/out".into()],
                        ..NodeHealth::default()
                    },
                )
                .await;
            // Handed back, so the session and queryable outlive the reply.
            (health, node)
        });
        let got = read(&asker, "looping", PATIENCE).await.unwrap();
        assert_eq!(
            (got.node.as_str(), got.started_unix_ns, got.outputs),
            ("looping", 7, vec!["test/out".to_owned()])
        );
        serving.await.unwrap();
    }
}
