//! Contract: `run --live PORT` serves the run's topics to Foxglove over its WebSocket
//! protocol on 127.0.0.1: a client sees the channels advertised and, once subscribed,
//! receives the planner's commands while the robot drives.

use record::CommandRecord;
use sim_bridge::{run, ClockMode, RunOptions, Scenario};
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tests::scenario_path;
use tungstenite::client::IntoClientRequest;
use tungstenite::Message;

fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.local_addr().unwrap().port()
}

#[test]
fn a_live_client_sees_the_channels_and_receives_commands() {
    let port = free_port();
    let scenario = Scenario::from_file(&scenario_path("humanoid/no_obstacle.toml")).unwrap();
    let runner = std::thread::spawn(move || {
        let options = RunOptions {
            clock: ClockMode::Realtime,
            live_port: Some(port),
            ..RunOptions::default()
        };
        run(&scenario, &options)
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    let url = format!("ws://127.0.0.1:{port}");
    // The server starts with the run; a refused connection means not yet.
    let stream = loop {
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => break s,
            Err(e) => {
                assert!(Instant::now() < deadline, "no live server on {port}: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    };
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut request = url.into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut socket, _) = tungstenite::client(request, stream).unwrap();
    let mut cmd_channel = None;
    let mut topics = Vec::new();
    let mut command: Option<CommandRecord> = None;
    while command.is_none() {
        assert!(Instant::now() < deadline, "advertised only {topics:?}");
        match socket.read().unwrap() {
            Message::Text(text) => {
                let v: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
                if v["op"] != "advertise" {
                    continue;
                }
                for c in v["channels"].as_array().unwrap() {
                    let topic = c["topic"].as_str().unwrap().to_owned();
                    if topic == "/g1/cmd" {
                        assert_eq!(c["encoding"], "json");
                        cmd_channel = c["id"].as_u64();
                        let subscribe = serde_json::json!({
                            "op": "subscribe",
                            "subscriptions": [{"id": 7, "channelId": cmd_channel}],
                        });
                        socket
                            .send(Message::Text(subscribe.to_string().into()))
                            .unwrap();
                    }
                    topics.push(topic);
                }
            }
            // Opcode 1: message data, subscription id, log time, payload.
            Message::Binary(data)
                if data.len() > 13 && data[0] == 1 && data[1..5] == 7u32.to_le_bytes() =>
            {
                let c: CommandRecord = serde_json::from_slice(&data[13..]).unwrap();
                // The robot is driving: a command that moves it.
                if c.velocity_base.vx_mps.abs() + c.velocity_base.vy_mps.abs() > 0.0 {
                    command = Some(c);
                }
            }
            _ => {}
        }
    }
    assert!(cmd_channel.is_some());
    for expected in ["/g1/lidar", "/g1/pose", "/tf", "/world/obstacles"] {
        assert!(
            topics.iter().any(|t| t == expected),
            "{expected} not in {topics:?}"
        );
    }
    let command = command.unwrap();
    assert_eq!(command.robot_id, "g1");
    drop(socket);
    let summary = runner.join().unwrap().unwrap();
    assert!(summary.passed, "{:?}", summary.failures);
}
