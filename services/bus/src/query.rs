//! Asking a node a question (health, configuration) and waiting for someone to answer.
//!
//! A Zenoh `get` goes to the queryables that match *at that moment*. Right after a node starts,
//! or right after a peer (re)joins, discovery may not have carried the node's queryable to us
//! yet: the get then completes at once with no reply at all, which looks exactly like a node
//! that is gone. [`ask`] tells the two apart the only way one can: it asks again until a reply
//! arrives or the deadline passes, and a failure says how long and how often it asked.

use std::time::Duration;

use tokio::time::Instant;

/// How long one `get` waits for its replies before it is tried again.
const ATTEMPT_TIMEOUT: Duration = Duration::from_secs(2);
/// The pause between two unanswered tries (discovery usually settles within milliseconds).
const RETRY_PAUSE: Duration = Duration::from_millis(50);

/// The first reply to a query: the payload of an ok reply, or the text of an error reply.
pub type Answer = Result<Vec<u8>, String>;

/// No one answered on `key` before the deadline.
#[derive(Debug, thiserror::Error)]
#[error("no reply on {key} after {attempts} tries over {waited:?}{}", last_error.as_deref().map(|e| format!(" (last error: {e})")).unwrap_or_default())]
pub struct Unanswered {
    pub key: String,
    pub attempts: u32,
    pub waited: Duration,
    /// The session's own error on the last try, if the get itself failed.
    pub last_error: Option<String>,
}

/// Queries `key` (with `payload`, if any) until some queryable replies or `patience` runs out;
/// returns the first reply.
pub async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Option<&[u8]>,
    patience: Duration,
) -> Result<Answer, Unanswered> {
    let started = Instant::now();
    let deadline = started + patience;
    let mut attempts = 0;
    let mut last_error = None;
    loop {
        attempts += 1;
        let left = deadline.saturating_duration_since(Instant::now());
        let mut get = session
            .get(key)
            .timeout(ATTEMPT_TIMEOUT.min(left.max(Duration::from_millis(1))));
        if let Some(payload) = payload {
            get = get.payload(payload.to_vec());
        }
        match get.await {
            Ok(replies) => {
                if let Ok(reply) = replies.recv_async().await {
                    return Ok(match reply.result() {
                        Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                        Err(err) => Err(err.payload().try_to_string().map_or_else(
                            |_| format!("{} bytes of non-UTF-8 error", err.payload().len()),
                            |text| text.into_owned(),
                        )),
                    });
                }
                // The channel closed with no reply: no queryable matched (yet).
            }
            Err(err) => last_error = Some(err.to_string()),
        }
        if Instant::now() + RETRY_PAUSE >= deadline {
            return Err(Unanswered {
                key: key.to_owned(),
                attempts,
                waited: started.elapsed(),
                last_error,
            });
        }
        tokio::time::sleep(RETRY_PAUSE).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::BusArgs;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_queryable_declared_after_the_first_try_is_still_answered() {
        crate::logging::init();
        let bus = BusArgs::loopback(crate::config::free_loopback_port().unwrap());
        let asker = bus.open().await.unwrap();
        let answerer = bus.open().await.unwrap();
        // The queryable appears only after the asker has already been turned away a few times.
        let late = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(300)).await;
            let queryable = answerer.declare_queryable("test/ask").await.unwrap();
            let query = queryable.recv_async().await.unwrap();
            query.reply("test/ask", "here").await.unwrap();
            // Handed back, so the session outlives the reply it sent.
            (answerer, queryable)
        });
        let answer = ask(&asker, "test/ask", None, Duration::from_secs(20))
            .await
            .expect("answered once the queryable is there");
        assert_eq!(answer, Ok(b"here".to_vec()));
        late.await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn nobody_answering_is_an_error_that_says_how_long_it_asked() {
        crate::logging::init();
        let session = BusArgs::loopback(crate::config::free_loopback_port().unwrap())
            .open()
            .await
            .unwrap();
        let error = ask(&session, "test/nobody", None, Duration::from_millis(400))
            .await
            .unwrap_err();
        assert!(error.attempts >= 2, "{error}");
        assert!(error.waited >= Duration::from_millis(300), "{error}");
        assert!(
            error
                .to_string()
                .starts_with("no reply on test/nobody after"),
            "{error}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_error_reply_comes_back_as_its_text() {
        crate::logging::init();
        let bus = BusArgs::loopback(crate::config::free_loopback_port().unwrap());
        let asker = bus.open().await.unwrap();
        let answerer = bus.open().await.unwrap();
        let queryable = answerer.declare_queryable("test/refuse").await.unwrap();
        let serve = tokio::spawn(async move {
            let query = queryable.recv_async().await.unwrap();
            query.reply_err("bad spec").await.unwrap();
            queryable
        });
        let answer = ask(&asker, "test/refuse", Some(b"x"), Duration::from_secs(20))
            .await
            .unwrap();
        assert_eq!(answer, Err("bad spec".to_owned()));
        serve.await.unwrap();
        drop(answerer);
    }
}
