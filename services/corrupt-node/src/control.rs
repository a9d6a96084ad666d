//! Runtime configuration over a Zenoh queryable on `robot/config/corrupt`.
//!
//! A query is the request, its reply the answer, so a controller learns in one round trip
//! whether its change took and what is in force now:
//!
//! | query payload                    | effect                          | reply                       |
//! |----------------------------------|---------------------------------|-----------------------------|
//! | none (or empty)                  | nothing                         | current `CorruptionConfig`  |
//! | `CorruptionConfig{spec, seed}`   | both replace the current config | the new `CorruptionConfig`  |
//! | anything invalid                 | nothing: the old config stays   | `reply_err` with the reason |
//!
//! A set carries the whole config: protobuf cannot tell an unset seed from seed 0, so the seed
//! in the message is always the one taken. The spec in replies is canonical (defaults spelled
//! out). Everything here is pure, so the protocol is tested without a network.

use crt_bus::wire::pb::CorruptionConfig;
use crt_corruption::Spec;
use prost::Message;

/// Largest config payload accepted; a spec is a short string.
pub const MAX_CONFIG_BYTES: usize = 4096;

/// The config in force.
#[derive(Debug, Clone, PartialEq)]
pub struct Active {
    pub spec: Spec,
    pub seed: u64,
}

impl Active {
    pub fn to_wire(&self) -> CorruptionConfig {
        CorruptionConfig {
            spec: self.spec.to_string(),
            seed: self.seed,
        }
    }
}

/// What a query asks for.
#[derive(Debug, PartialEq)]
pub enum Request {
    Report,
    Set(Active),
}

/// Decodes and validates a query payload. `Err` is the reason to send back.
pub fn parse_request(payload: Option<&[u8]>) -> Result<Request, String> {
    let bytes = match payload {
        None | Some([]) => return Ok(Request::Report),
        Some(bytes) => bytes,
    };
    if bytes.len() > MAX_CONFIG_BYTES {
        return Err(format!(
            "config payload of {} bytes exceeds the {MAX_CONFIG_BYTES}-byte limit",
            bytes.len()
        ));
    }
    let config = CorruptionConfig::decode(bytes)
        .map_err(|err| format!("payload is not a crt.v1.CorruptionConfig: {err}"))?;
    let spec: Spec = config
        .spec
        .parse()
        .map_err(|err| format!("invalid spec {:?}: {err}", config.spec))?;
    Ok(Request::Set(Active {
        spec,
        seed: config.seed,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encoded(spec: &str, seed: u64) -> Vec<u8> {
        CorruptionConfig {
            spec: spec.into(),
            seed,
        }
        .encode_to_vec()
    }

    #[test]
    fn no_payload_is_a_report() {
        assert_eq!(parse_request(None), Ok(Request::Report));
        assert_eq!(parse_request(Some(&[])), Ok(Request::Report));
    }

    #[test]
    fn a_valid_config_sets_spec_and_seed() {
        let request = parse_request(Some(&encoded("water-drops", 5))).unwrap();
        let Request::Set(active) = request else {
            panic!("{request:?}")
        };
        assert_eq!(
            active.to_wire(),
            CorruptionConfig {
                spec: "water-drops:8".into(),
                seed: 5
            }
        );
    }

    #[test]
    fn an_invalid_spec_is_refused_with_the_parsers_reason() {
        let reason = parse_request(Some(&encoded("fog@2", 0))).unwrap_err();
        assert!(reason.contains("unknown corruption \"fog\""), "{reason}");
        assert!(reason.contains("gaussian-noise"), "{reason}");
    }

    #[test]
    fn garbage_and_oversized_payloads_are_refused() {
        let garbage = parse_request(Some(b"\xff\xff\xff")).unwrap_err();
        assert!(
            garbage.contains("not a crt.v1.CorruptionConfig"),
            "{garbage}"
        );
        let huge = parse_request(Some(&vec![b'a'; MAX_CONFIG_BYTES + 1])).unwrap_err();
        assert!(huge.contains("limit"), "{huge}");
    }
}
