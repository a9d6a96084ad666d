//! The bus end to end: real Zenoh sessions on a loopback port, in one process.

use std::time::Duration;

use crt_bus::wire::{Encoding, Frame, Image};
use crt_bus::{BusArgs, HopPublisher, LatestSubscriber, Limits};
use prost::Message;

const TIMEOUT: Duration = Duration::from_secs(10);

fn free_port() -> u16 {
    crt_bus::config::free_loopback_port().expect("a free loopback port")
}

fn frame(step: u64, side: u32) -> Frame {
    Frame {
        episode: 3,
        step,
        seed: 42,
        images: vec![Image {
            camera: "corner2".into(),
            width: side,
            height: side,
            encoding: Encoding::Rgb8 as i32,
            data: (0..side * side * 3).map(|i| (i % 251) as u8).collect(),
        }],
        state: vec![0.5, -0.25, 1.0],
        instruction: "reach the goal".into(),
        task: "metaworld/reach-v3".into(),
        ..Frame::default()
    }
}

struct Pair {
    _publisher_session: zenoh::Session,
    _subscriber_session: zenoh::Session,
    publisher: HopPublisher,
    subscriber: LatestSubscriber<Frame>,
}

async fn pair(key: &str) -> Pair {
    crt_bus::logging::init();
    let bus = BusArgs::loopback(free_port());
    let subscriber_session = bus.open().await.unwrap();
    let publisher_session = bus.open().await.unwrap();
    let subscriber =
        LatestSubscriber::<Frame>::declare(&subscriber_session, key, Limits::default())
            .await
            .unwrap();
    let publisher = HopPublisher::declare(&publisher_session, key, "test-source")
        .await
        .unwrap();
    assert!(
        publisher.wait_for_subscriber(TIMEOUT).await.unwrap(),
        "the two loopback sessions never found each other"
    );
    Pair {
        _publisher_session: publisher_session,
        _subscriber_session: subscriber_session,
        publisher,
        subscriber,
    }
}

async fn recv(subscriber: &LatestSubscriber<Frame>) -> crt_bus::Received<Frame> {
    tokio::time::timeout(TIMEOUT, subscriber.recv())
        .await
        .unwrap_or_else(|_| panic!("no frame arrived within {TIMEOUT:?}"))
}

/// Publishes frames of rising steps, from `first`, until `subscriber` receives one: for links
/// that are still forming, where a put may find no route yet. Returns the step that arrived.
async fn publish_until_received(
    publisher: &HopPublisher,
    subscriber: &LatestSubscriber<Frame>,
    first: u64,
    awaited: &str,
) -> u64 {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    let mut step = first;
    loop {
        publisher.publish(&mut frame(step, 4), 0).await.unwrap();
        if let Ok(received) =
            tokio::time::timeout(Duration::from_millis(200), subscriber.recv()).await
        {
            assert!(
                (first..=step).contains(&received.message.step),
                "a frame from before this exchange: {received:?}"
            );
            return received.message.step;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "awaited {awaited} for {TIMEOUT:?}; sent steps {first}..={step}, none arrived"
        );
        step += 1;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_crosses_two_sessions_with_its_hop() {
    let pair = pair("test/frames").await;
    let mut sent = frame(7, 16);
    let before = crt_bus::wire::now_unix_ns();
    pair.publisher.publish(&mut sent, before).await.unwrap();

    let received = recv(&pair.subscriber).await;
    let got = &received.message;
    assert_eq!((got.episode, got.step, got.seed), (3, 7, 42));
    assert_eq!(got.images, sent.images);
    assert_eq!(got.state, vec![0.5, -0.25, 1.0]);
    assert_eq!(got.instruction, "reach the goal");
    assert_eq!(got.hops.len(), 1);
    let hop = &got.hops[0];
    assert_eq!(hop.node, "test-source");
    assert_eq!(hop.recv_unix_ns, before);
    assert!(hop.send_unix_ns >= before);
    assert!(received.recv_unix_ns >= hop.send_unix_ns);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_payloads_are_counted_and_the_next_good_frame_arrives() {
    let pair = pair("test/hostile").await;
    let stats = pair.subscriber.stats();

    let truncated = {
        let bytes = frame(1, 8).encode_to_vec();
        bytes[..bytes.len() - 10].to_vec()
    };
    let lying = Frame {
        images: vec![Image {
            camera: "corner2".into(),
            width: 100_000,
            height: 100_000,
            encoding: Encoding::Rgb8 as i32,
            data: vec![0; 12].into(),
        }],
        ..Frame::default()
    }
    .encode_to_vec();
    let hostile = [
        b"definitely not protobuf \xff\xff".to_vec(),
        truncated,
        lying,
    ];

    // One at a time, each consumed before the next, so the latest-only slot drops none.
    for payload in hostile {
        let rejected = stats.snapshot().rejected;
        pair.publisher.publish_raw(payload).await.unwrap();
        let deadline = tokio::time::Instant::now() + TIMEOUT;
        let waiting = tokio::time::timeout(Duration::from_millis(300), pair.subscriber.recv());
        assert!(
            waiting.await.is_err(),
            "a hostile payload was delivered as a frame"
        );
        while stats.snapshot().rejected == rejected {
            assert!(
                tokio::time::Instant::now() < deadline,
                "payload never counted"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    pair.publisher.publish(&mut frame(2, 8), 0).await.unwrap();
    assert_eq!(recv(&pair.subscriber).await.message.step, 2);

    let snapshot = stats.snapshot();
    assert_eq!(snapshot.rejected, 3);
    assert_eq!(snapshot.accepted, 1);
    assert_eq!(snapshot.dropped, 0);
    assert_eq!(snapshot.rejected_by_kind.get("malformed"), Some(&2));
    assert_eq!(snapshot.rejected_by_kind.get("bad_dimensions"), Some(&1));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_consumer_gets_the_newest_frame_and_the_rest_are_counted_dropped() {
    let pair = pair("test/burst").await;
    let stats = pair.subscriber.stats();
    const BURST: u64 = 20;
    for step in 0..BURST {
        pair.publisher
            .publish(&mut frame(step, 8), 0)
            .await
            .unwrap();
    }
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while stats.snapshot().arrived < BURST {
        assert!(
            tokio::time::Instant::now() < deadline,
            "burst never fully arrived"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(recv(&pair.subscriber).await.message.step, BURST - 1);
    let snapshot = stats.snapshot();
    assert_eq!(snapshot.accepted, 1);
    assert_eq!(snapshot.dropped, BURST - 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_peers_mesh_through_the_rendezvous_and_survive_its_holder_leaving() {
    crt_bus::logging::init();
    let bus = BusArgs::loopback(free_port());
    // The first session takes the rendezvous port; the other two meet through it.
    let holder = bus.open().await.unwrap();
    let source_session = bus.open().await.unwrap();
    let sink_session = bus.open().await.unwrap();
    let subscriber =
        LatestSubscriber::<Frame>::declare(&sink_session, "test/mesh", Limits::default())
            .await
            .unwrap();
    let publisher = HopPublisher::declare(&source_session, "test/mesh", "source")
        .await
        .unwrap();
    assert!(publisher.wait_for_subscriber(TIMEOUT).await.unwrap());

    // Gossip gave source and sink a direct link, so the holder can go. Frames may find no route
    // while the routing tables forget the holder, so the source sends until one arrives.
    holder.close().await.unwrap();
    drop(holder);
    publish_until_received(&publisher, &subscriber, 5, "a frame after the holder left").await;

    // A node started after the holder left takes the free rendezvous, and the joiners' connect
    // retries bring it into the mesh.
    let late_session = bus.open().await.unwrap();
    let late = LatestSubscriber::<Frame>::declare(&late_session, "test/mesh", Limits::default())
        .await
        .unwrap();
    publish_until_received(&publisher, &late, 1_000, "the late node joining the mesh").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nodes_racing_for_the_rendezvous_still_meet() {
    crt_bus::logging::init();
    let bus = BusArgs::loopback(free_port());
    // Both see the port free; one binds it, the other's open fails over to joining.
    let (first, second) = tokio::join!(bus.open(), bus.open());
    let (first, second) = (first.unwrap(), second.unwrap());
    let subscriber = LatestSubscriber::<Frame>::declare(&first, "test/race", Limits::default())
        .await
        .unwrap();
    let publisher = HopPublisher::declare(&second, "test/race", "racer")
        .await
        .unwrap();
    assert!(
        publisher.wait_for_subscriber(TIMEOUT).await.unwrap(),
        "the racers never met"
    );
    publisher.publish(&mut frame(1, 4), 0).await.unwrap();
    assert_eq!(recv(&subscriber).await.message.step, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_shared_memory_on_frames_arrive_in_it_every_one_and_in_order() {
    crt_bus::logging::init();
    let bus = BusArgs {
        shm: Some(crt_bus::config::Switch::On),
        ..BusArgs::loopback(free_port())
    };
    let subscriber_session = bus.open().await.unwrap();
    let publisher_session = bus.open().await.unwrap();
    let subscriber =
        LatestSubscriber::<Frame>::declare(&subscriber_session, "test/shm", Limits::default())
            .await
            .unwrap();
    let pool = bus.frame_pool().unwrap().expect("shared memory is on");
    let publisher = HopPublisher::declare(&publisher_session, "test/shm", "test-source")
        .await
        .unwrap()
        .with_shm(Some(pool.clone()));
    assert!(publisher.wait_for_subscriber(TIMEOUT).await.unwrap());
    // A frame that gets through first: the link's SHM probe may still be under way.
    let first = publish_until_received(&publisher, &subscriber, 0, "a first frame").await;
    let in_shm_before = subscriber.stats().arrived_in_shm();
    for step in first + 1..first + 21 {
        let mut sent = frame(step, 120);
        publisher.publish(&mut sent, 0).await.unwrap();
        let received = recv(&subscriber).await.message;
        assert_eq!(received.step, step);
        assert_eq!(received.images, sent.images);
    }
    assert_eq!(subscriber.stats().arrived_in_shm() - in_shm_before, 20);
    assert_eq!(pool.stats().fallbacks(), 0);
    assert!(pool.stats().written() >= 21);
}

#[test]
fn shared_memory_off_means_no_pool() {
    let bus = BusArgs {
        shm: Some(crt_bus::config::Switch::Off),
        ..BusArgs::loopback(free_port())
    };
    assert!(!bus.shm_enabled().unwrap());
    assert!(bus.frame_pool().unwrap().is_none());
    assert!(
        BusArgs::loopback(free_port()).shm_enabled().unwrap(),
        "on in the loopback default"
    );
}
