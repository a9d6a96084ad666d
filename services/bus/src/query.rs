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

/// One reply to a query that matched several queryables: the key it came from and its answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    pub key: String,
    pub answer: Answer,
}

/// Queries `key` (with `payload`, if any) until some queryable replies or `patience` runs out;
/// returns the first reply.
pub async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Option<&[u8]>,
    patience: Duration,
) -> Result<Answer, Unanswered> {
    let mut replies = ask_until_answered(session, key, payload, patience, Wanted::First).await?;
    // `ask_until_answered` returns only once it holds at least one reply.
    Ok(replies.swap_remove(0).answer)
}

/// Like [`ask`], for a key that may match several queryables (`robot/health/**`): queries until
/// some queryable replies, then returns every reply to that query, in the order they came.
///
/// "Every" means every queryable discovery had carried to us when that query went out; a node
/// that joined a moment later answers the next call.
pub async fn ask_all(
    session: &zenoh::Session,
    key: &str,
    payload: Option<&[u8]>,
    patience: Duration,
) -> Result<Vec<Reply>, Unanswered> {
    ask_until_answered(session, key, payload, patience, Wanted::All).await
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Wanted {
    First,
    All,
}

/// The retry loop of [`ask`] and [`ask_all`]: never returns an empty list.
async fn ask_until_answered(
    session: &zenoh::Session,
    key: &str,
    payload: Option<&[u8]>,
    patience: Duration,
    wanted: Wanted,
) -> Result<Vec<Reply>, Unanswered> {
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
                // The channel closes once every matched queryable has answered, or at the
                // attempt's timeout; closed with nothing in it, no queryable matched (yet).
                let mut got = Vec::new();
                while let Ok(reply) = replies.recv_async().await {
                    if is_session_timeout(&reply) {
                        continue;
                    }
                    got.push(decode_reply(&reply, key));
                    if wanted == Wanted::First {
                        break;
                    }
                }
                if !got.is_empty() {
                    return Ok(got);
                }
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

/// The error reply Zenoh itself gives a query that a queryable matched but did not answer within
/// the attempt's timeout (a busy node), from the session or from the routing in between: the text
/// "Timeout", which no node of ours replies with. Not an answer, so the query is asked again.
fn is_session_timeout(reply: &zenoh::query::Reply) -> bool {
    reply
        .result()
        .is_err_and(|err| err.payload().to_bytes().as_ref() == ZENOH_TIMEOUT)
}

const ZENOH_TIMEOUT: &[u8] = b"Timeout";

/// An ok reply's key and payload, or an error reply's text (its key is the one asked: an error
/// reply names none).
fn decode_reply(reply: &zenoh::query::Reply, asked: &str) -> Reply {
    match reply.result() {
        Ok(sample) => Reply {
            key: sample.key_expr().as_str().to_owned(),
            answer: Ok(sample.payload().to_bytes().into_owned()),
        },
        Err(err) => Reply {
            key: asked.to_owned(),
            answer: Err(err.payload().try_to_string().map_or_else(
                |_| format!("{} bytes of non-UTF-8 error", err.payload().len()),
                |text| text.into_owned(),
            )),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_queryable_declared_after_the_first_try_is_still_answered() {
        let (asker, answerer) = crate::test_sessions::two().await;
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
    async fn ask_all_returns_every_queryable_s_reply_with_its_key() {
        let (asker, answerer) = crate::test_sessions::two().await;
        let mut queryables = Vec::new();
        for name in ["a", "b"] {
            let key = format!("test/all/{name}");
            let queryable = answerer.declare_queryable(key.clone()).await.unwrap();
            queryables.push(tokio::spawn(async move {
                while let Ok(query) = queryable.recv_async().await {
                    query.reply(key.clone(), key.clone()).await.unwrap();
                }
            }));
        }
        // Each asked by name first, so discovery has carried both before the wildcard goes out.
        for name in ["a", "b"] {
            let key = format!("test/all/{name}");
            assert_eq!(
                ask(&asker, &key, None, Duration::from_secs(20))
                    .await
                    .unwrap(),
                Ok(key.clone().into_bytes())
            );
        }
        let mut replies = ask_all(&asker, "test/all/**", None, Duration::from_secs(20))
            .await
            .unwrap();
        replies.sort_by(|x, y| x.key.cmp(&y.key));
        let seen: Vec<(&str, Answer)> = replies
            .iter()
            .map(|reply| (reply.key.as_str(), reply.answer.clone()))
            .collect();
        assert_eq!(
            seen,
            [
                ("test/all/a", Ok(b"test/all/a".to_vec())),
                ("test/all/b", Ok(b"test/all/b".to_vec())),
            ]
        );
        for task in queryables {
            task.abort();
        }
        drop(answerer);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn nobody_answering_is_an_error_that_says_how_long_it_asked() {
        let session = crate::test_sessions::one().await;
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
    async fn a_node_too_busy_for_the_first_try_is_asked_again() {
        let (asker, answerer) = crate::test_sessions::two().await;
        let queryable = answerer.declare_queryable("test/busy").await.unwrap();
        let serve = tokio::spawn(async move {
            // The first query is answered only after its try has timed out; the next at once.
            let first = queryable.recv_async().await.unwrap();
            tokio::time::sleep(ATTEMPT_TIMEOUT + Duration::from_millis(300)).await;
            drop(first);
            let second = queryable.recv_async().await.unwrap();
            second.reply("test/busy", "here").await.unwrap();
            queryable
        });
        let answer = ask(&asker, "test/busy", None, Duration::from_secs(20))
            .await
            .expect("answered on a later try");
        assert_eq!(
            answer,
            Ok(b"here".to_vec()),
            "the session's timeout is not a reply"
        );
        serve.await.unwrap();
        drop(answerer);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_error_reply_comes_back_as_its_text() {
        let (asker, answerer) = crate::test_sessions::two().await;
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
