//! Property tests of every decoder of device input (issue 22): COBS, whole frames, the frame
//! stream, each message's body, SLCAN and fdcanusb lines, the ODrive, MIT and moteus payloads, and the host link as a
//! whole: over generated inputs, well-formed and not, nothing panics and no implausible value
//! reaches the estimator or the rig.
//!
//! The case count is proptest's: 256 by default, `PROPTEST_CASES=1000000` for a long run.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use proptest::prelude::*;
use twip_bridge::can::mit::{MitConfig, MitMotors, MitRanges, MitReply};
use twip_bridge::can::moteus::{self, MoteusConfig, MoteusMotors};
use twip_bridge::can::odrive::{DriveMessage, Heartbeat, OdriveConfig, OdriveGeneration, OdriveMotors};
use twip_bridge::can::slcan::{self, MAX_LINE, Reply, SlcanDecoder};
use twip_bridge::can::{CanFrame, ExtendedId, Frame, StandardId, fd_length, fdcanusb};
use twip_bridge::cobs;
use twip_bridge::core::BridgeConfig;
use twip_bridge::emulator::{Emulator, EmulatorConfig};
use twip_bridge::host::{Control, HostLink, LinkConfig, LinkEvent};
use twip_bridge::message::{
    Hello, ImuSample, MAX_FRAME, MAX_WIRE_FRAME, Message, Status, WheelSample, decode_frame, encode_frame,
};
use twip_bridge::motors::{MotorDriver, SerialMotors};
use twip_bridge::plausibility::{MAX_SAMPLE_RATE_HZ, WheelLimits};
use twip_bridge::stream::{Decoded, FrameDecoder};

const MS: u64 = 1_000_000;

/// Bytes with many delimiters (a third of them 0x00), as a stream of frames and noise has.
fn stream_bytes(max: usize) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(prop_oneof![1 => Just(0u8), 2 => any::<u8>()], 0..max)
}

fn arb_hello() -> impl Strategy<Value = Hello> {
    (
        any::<u16>(),
        any::<u16>(),
        any::<u16>(),
        any::<u16>(),
        any::<u32>(),
        any::<u32>(),
        any::<u32>(),
        any::<u16>(),
        any::<u16>(),
    )
        .prop_map(|(v, caps, imu, wheel, cpr, torque, id, fw, wd)| Hello {
            protocol_version: v,
            capabilities: caps,
            imu_rate_hz: imu,
            wheel_rate_hz: wheel,
            encoder_counts_per_rev: cpr,
            max_torque_nm: f32::from_bits(torque),
            device_id: id,
            firmware_version: fw,
            max_watchdog_ms: wd,
        })
}

fn f32_bits() -> impl Strategy<Value = f32> {
    any::<u32>().prop_map(f32::from_bits)
}

/// Any message of the protocol, every field any value (NaN and infinities included).
fn arb_message() -> impl Strategy<Value = Message> {
    prop_oneof![
        arb_hello().prop_map(Message::Hello),
        any::<u16>().prop_map(|v| Message::HelloRequest { protocol_version: v }),
        (
            any::<u32>(),
            [f32_bits(), f32_bits(), f32_bits()],
            [f32_bits(), f32_bits(), f32_bits()],
            f32_bits()
        )
            .prop_map(|(t_us, g, a, p)| Message::Imu(ImuSample {
                t_us,
                gyro_rad_s: g,
                accel_m_s2: a,
                fused_pitch_rad: p,
            })),
        (any::<u32>(), any::<[i32; 2]>(), [f32_bits(), f32_bits()]).prop_map(|(t_us, counts, v)| Message::Wheel(
            WheelSample {
                t_us,
                counts,
                counts_per_s: v,
            }
        )),
        [f32_bits(), f32_bits()].prop_map(|t| Message::Torque { torque_nm: t }),
        (any::<bool>(), any::<u16>()).prop_map(|(arm, watchdog_ms)| Message::Arm { arm, watchdog_ms }),
        (
            any::<u32>(),
            any::<u8>(),
            any::<u16>(),
            any::<u16>(),
            [f32_bits(), f32_bits()]
        )
            .prop_map(|(t_us, state, faults, rx_bad_frames, t)| Message::Status(Status {
                t_us,
                state,
                faults,
                rx_bad_frames,
                applied_torque_nm: t,
            })),
        any::<u64>().prop_map(|host_t0| Message::Ping { host_t0 }),
        (any::<u64>(), any::<u32>(), any::<u32>()).prop_map(|(host_t0, rx, tx)| Message::Pong {
            host_t0,
            device_rx_us: rx,
            device_tx_us: tx,
        }),
        any::<u32>().prop_map(|uptime_ms| Message::Heartbeat { uptime_ms }),
    ]
}

fn wire(seq: u8, m: &Message) -> Vec<u8> {
    let mut out = [0u8; MAX_WIRE_FRAME];
    let n = encode_frame(seq, m, &mut out);
    out[..n].to_vec()
}

proptest! {
    #[test]
    fn cobs_decodes_any_input_without_panic_and_round_trips(data in prop::collection::vec(any::<u8>(), 0..=MAX_FRAME), noise in prop::collection::vec(any::<u8>(), 0..200)) {
        let mut out = [0u8; MAX_FRAME];
        if let Ok(n) = cobs::decode(&noise, &mut out) {
            prop_assert!(n <= MAX_FRAME);
        }
        let mut encoded = [0u8; cobs::max_encoded_len(MAX_FRAME)];
        let n = cobs::encode(&data, &mut encoded).unwrap();
        prop_assert!(!encoded[..n].contains(&0));
        let m = cobs::decode(&encoded[..n], &mut out).unwrap();
        prop_assert_eq!(&out[..m], &data[..]);
    }

    #[test]
    fn every_message_round_trips_bit_for_bit(seq in any::<u8>(), m in arb_message()) {
        let bytes = wire(seq, &m);
        let (&delimiter, body) = bytes.split_last().unwrap();
        prop_assert_eq!(delimiter, 0);
        let (s, back) = decode_frame(body).unwrap();
        prop_assert_eq!(s, seq);
        // NaN ≠ NaN: compare the frames the two encode to.
        prop_assert_eq!(wire(seq, &back), bytes);
    }

    #[test]
    fn a_body_of_any_type_and_length_decodes_or_is_refused_without_panic(kind in any::<u8>(), body in prop::collection::vec(any::<u8>(), 0..80)) {
        if let Ok(m) = Message::decode_body(kind, &body) {
            prop_assert_eq!(m.kind(), kind);
        }
    }

    #[test]
    fn a_frame_stream_of_noise_and_frames_never_panics_and_counts_every_frame(
        messages in prop::collection::vec((any::<u8>(), arb_message()), 0..20),
        noise in prop::collection::vec(stream_bytes(80), 0..20),
        split in 1usize..70,
    ) {
        let mut stream = Vec::new();
        for (k, (seq, m)) in messages.iter().enumerate() {
            if let Some(n) = noise.get(k) {
                stream.extend_from_slice(n);
                stream.push(0); // the noise ends before the frame starts
            }
            stream.extend(wire(*seq, m));
        }
        let mut d = FrameDecoder::new();
        let mut good = Vec::new();
        for chunk in stream.chunks(split) {
            d.push(chunk, |x| if let Decoded::Frame(m) = x { good.push(m) });
        }
        let c = d.counters();
        let delimiters = stream.iter().filter(|b| **b == 0).count() as u64;
        prop_assert!(c.frames + c.bad_frames + c.unknown_type <= delimiters);
        // Every frame sent whole after a delimiter arrives (the noise cannot eat it).
        prop_assert!(c.frames as usize >= messages.len(), "{} of {}", c.frames, messages.len());
        prop_assert_eq!(c.bytes, stream.len() as u64);
    }

    #[test]
    fn slcan_lines_of_any_bytes_never_panic_and_frames_round_trip(
        noise in prop::collection::vec(any::<u8>(), 0..200),
        id in any::<u32>(),
        extended in any::<bool>(),
        remote in any::<bool>(),
        data in prop::collection::vec(any::<u8>(), 0..=8),
        stamp in prop::option::of(any::<u16>()),
    ) {
        let mut d = SlcanDecoder::new();
        d.push(&noise, |r| if let Reply::Frame(f, _) = r { assert!(f.dlc() <= 8) });
        let _ = slcan::parse_frame(&noise);
        let frame = match (extended, remote) {
            (false, false) => CanFrame::new(StandardId::new((id & 0x7FF) as u16).unwrap(), &data),
            (true, false) => CanFrame::new(ExtendedId::new(id & 0x1FFF_FFFF).unwrap(), &data),
            (false, true) => CanFrame::new_remote(StandardId::new((id & 0x7FF) as u16).unwrap(), data.len()),
            (true, true) => CanFrame::new_remote(ExtendedId::new(id & 0x1FFF_FFFF).unwrap(), data.len()),
        }
        .unwrap();
        // The adapter's timestamps count ms modulo 60 000.
        let stamp = stamp.map(|t| t % 60_000);
        let mut line = [0u8; MAX_LINE];
        let n = slcan::encode_frame(&frame, stamp, &mut line);
        prop_assert_eq!(line[n - 1], b'\r');
        prop_assert_eq!(slcan::parse_frame(&line[..n - 1]), Some((frame, stamp)));
        let mut got = Vec::new();
        d.push(b"\r", |_| {});
        d.push(&line[..n], |r| got.push(r));
        prop_assert_eq!(got, vec![Reply::Frame(frame, stamp)]);
    }

    #[test]
    fn odrive_payloads_of_any_command_decode_without_panic(cmd in 0u8..32, data in prop::collection::vec(any::<u8>(), 0..=8), v06 in any::<bool>()) {
        let g = if v06 { OdriveGeneration::Odrive06 } else { OdriveGeneration::Odrive05 };
        let _ = DriveMessage::decode(g, cmd, &data);
        if let Some(h) = Heartbeat::decode(g, &data) {
            prop_assert_eq!(Heartbeat::decode(g, &h.encode()), Some(h));
        }
    }

    #[test]
    fn mit_replies_of_any_bytes_decode_within_their_ranges(data in prop::collection::vec(any::<u8>(), 0..=8), model in 0usize..MitRanges::PRESETS.len()) {
        let r = MitRanges::PRESETS[model].1;
        if let Some(reply) = MitReply::decode(&data, &r) {
            // Within the range, up to the float formula's rounding.
            let within = |x: f32, lo: f32, hi: f32| x.is_finite() && x >= lo - 1e-3 * (hi - lo) && x <= hi + 1e-3 * (hi - lo);
            prop_assert!(within(reply.position, r.p_min, r.p_max), "{reply:?}");
            prop_assert!(within(reply.velocity, r.v_min, r.v_max), "{reply:?}");
            prop_assert!(within(reply.torque, r.t_min, r.t_max), "{reply:?}");
        }
    }
}

/// The wheel bounds the drivers are given in these tests: 100 rad/s, 1000 rad/s².
const WHEELS: WheelLimits = WheelLimits {
    rate_rad_s: 100.0,
    accel_rad_s2: 1000.0,
};

/// Frames of one drive protocol: (ms after the last, id, data).
fn drive_frames() -> impl Strategy<Value = Vec<(u8, u16, Vec<u8>)>> {
    prop::collection::vec((0u8..3, 0u16..0x80, prop::collection::vec(any::<u8>(), 0..=8)), 0..200)
}

/// Feeds `frames` to `m` and checks every reading it makes: finite, rates within the bound.
fn readings_stay_plausible(
    m: impl MotorDriver,
    frames: &[(u8, u16, Vec<u8>)],
    ids: &dyn Fn(u16) -> u16,
) -> Result<(), TestCaseError> {
    let frames: Vec<(u8, CanFrame)> = frames
        .iter()
        .map(|(dt, id, data)| (*dt, CanFrame::standard(ids(*id), data).unwrap()))
        .collect();
    frames_give_plausible_readings(m, &frames)
}

/// Feeds `frames` (ms after the last, frame) to `m` and checks every reading it makes.
fn frames_give_plausible_readings(mut m: impl MotorDriver, frames: &[(u8, CanFrame)]) -> Result<(), TestCaseError> {
    m.set_wheel_limits(WHEELS);
    let mut now = 0;
    for (dt, frame) in frames {
        now += u64::from(*dt) * MS;
        m.on_can(now, frame);
        let _ = m.take_rejection();
        if let Some(r) = m.take_wheels() {
            for k in 0..2 {
                prop_assert!(r.angle_rad[k].is_finite(), "{r:?}");
                if let Some(rate) = r.rate_rad_s[k] {
                    prop_assert!(
                        rate.is_finite() && rate.abs() <= WHEELS.rate_rad_s * (1.0 + 1e-9),
                        "{r:?}"
                    );
                }
            }
        }
        let mut out = Vec::new();
        m.flush_can(now, &mut |f| out.push(*f));
    }
    Ok(())
}

proptest! {
    #[test]
    fn odrive_readings_from_any_frames_are_plausible(frames in drive_frames(), v06 in any::<bool>(), near in any::<bool>()) {
        let g = if v06 { OdriveGeneration::Odrive06 } else { OdriveGeneration::Odrive05 };
        let m = OdriveMotors::new(OdriveConfig::defaults(g)).unwrap();
        // Nodes 0 and 1 (ids 0x00..0x3F) most of the time; any id otherwise.
        readings_stay_plausible(m, &frames, &|id| if near { id & 0x3F } else { id })?;
    }

    #[test]
    fn mit_readings_from_any_replies_are_plausible(frames in drive_frames()) {
        // Replies come on the master id 0 with the motor id (1 or 2) in byte 0.
        let frames: Vec<(u8, u16, Vec<u8>)> = frames
            .into_iter()
            .map(|(dt, id, mut data)| {
                if let Some(b) = data.first_mut() {
                    *b = 1 + (id % 2) as u8;
                }
                (dt, 0, data)
            })
            .collect();
        readings_stay_plausible(MitMotors::new(MitConfig::defaults(MitRanges::AK80_9)).unwrap(), &frames, &|id| id)?;
    }
}

/// A moteus reply's bytes: a well-formed status of any values (mode, position, velocity,
/// torque as any f32 bits, voltage, temperature, fault as any int8), or any bytes.
fn moteus_reply_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        (any::<u8>(), f32_bits(), f32_bits(), f32_bits(), any::<[u8; 3]>()).prop_map(|(m, p, v, t, tail)| {
            let mut b = vec![0x21, 0x00, m, 0x2f, 0x01];
            for x in [p, v, t] {
                b.extend_from_slice(&x.to_le_bytes());
            }
            b.extend_from_slice(&[0x23, 0x0d]);
            b.extend_from_slice(&tail);
            b
        }),
        prop::collection::vec(any::<u8>(), 0..=64),
    ]
}

/// `data` as a moteus reply from controller `from` to the host (padded with NOPs to an FD length).
fn moteus_frame(from: u8, mut data: Vec<u8>) -> CanFrame {
    data.resize(fd_length(data.len()).unwrap(), moteus::NOP);
    CanFrame::fd_auto(moteus::frame_id(from, 0, false), &data, true).unwrap()
}

proptest! {
    #[test]
    fn moteus_subframes_of_any_bytes_never_panic(data in prop::collection::vec(any::<u8>(), 0..=64)) {
        let status = moteus::Status::decode(&data);
        prop_assert_eq!(status.is_ok(), moteus::parse(&data, |_| {}).is_ok());
    }

    #[test]
    fn moteus_readings_from_any_replies_are_plausible(
        replies in prop::collection::vec((0u8..3, 1u8..=3, moteus_reply_bytes()), 0..200),
    ) {
        let frames: Vec<(u8, CanFrame)> = replies.into_iter().map(|(dt, from, b)| (dt, moteus_frame(from, b))).collect();
        frames_give_plausible_readings(MoteusMotors::new(MoteusConfig::defaults()).unwrap(), &frames)?;
    }

    #[test]
    fn fdcanusb_lines_of_any_bytes_never_panic_and_frames_round_trip(
        noise in prop::collection::vec(any::<u8>(), 0..300),
        id in 0u32..0x2000_0000,
        data in prop::collection::vec(any::<u8>(), 0..=64),
        brs in any::<bool>(),
    ) {
        let mut d = fdcanusb::LineDecoder::new();
        d.push(&noise, |line| {
            let _ = fdcanusb::parse_adapter_line(line);
            let _ = fdcanusb::parse_host_line(line);
        });
        let mut padded = data.clone();
        padded.resize(fd_length(data.len()).unwrap(), 0x50);
        let frame = CanFrame::fd_auto(id, &padded, brs).unwrap();
        let mut line = [0u8; fdcanusb::MAX_LINE];
        let n = fdcanusb::encode_rcv(&frame, &mut line);
        let mut got = Vec::new();
        d.push(b"\n", |_| {});
        d.push(&line[..n], |l| got.push(fdcanusb::parse_adapter_line(l)));
        prop_assert_eq!(got, vec![fdcanusb::AdapterLine::Rcv(frame)]);
        let n = fdcanusb::encode_send(&frame, &mut line);
        prop_assert_eq!(fdcanusb::parse_host_line(&line[..n]), fdcanusb::HostLine::Send(frame));
    }
}

/// One step of a generated serial device: a healthy IMU and wheel sample (the body upright, the
/// wheels rolling slowly), perhaps one field changed to any value, perhaps a Pong or a Status of
/// any values, perhaps noise.
#[derive(Clone, Debug)]
struct Step {
    /// Which field to change (0: none), and the bits to put there.
    tamper: (u8, u32),
    /// A Pong of these values (`echo`: answer the last Ping instead of `host_t0`).
    pong: Option<(bool, u64, u32, u32)>,
    /// A Status of any values.
    status: Option<(u8, u16, u32, u32)>,
    /// Noise before the samples.
    noise: Vec<u8>,
}

fn steps() -> impl Strategy<Value = Vec<Step>> {
    let step = (
        (0u8..16, any::<u32>()),
        prop::option::weighted(0.1, (any::<bool>(), any::<u64>(), any::<u32>(), 0u32..3000)),
        prop::option::weighted(0.05, (0u8..4, any::<u16>(), any::<u32>(), any::<u32>())),
        prop::collection::vec(any::<u8>(), 0..4),
    )
        .prop_map(|(tamper, pong, status, noise)| Step {
            tamper,
            pong,
            status,
            noise,
        });
    prop::collection::vec(step, 1..1200)
}

/// Runs a generated device through a [`HostLink`] and checks every state it emits against the
/// link's own bounds: finite, φ̇ within the gyro's range, ẋ within what the wheel bound and φ̇
/// allow (a differentiated rate adds at most two counts over half the fastest sample period),
/// φ within the complementary filter's reach of ±(π + the pitch offset) under that gyro.
fn states_stay_plausible(hello: Hello, steps: &[Step]) -> Result<(), TestCaseError> {
    let config: LinkConfig = BridgeConfig::defaults(&twip_plant::PlantConfig::paper()).link;
    let mut link = HostLink::new(config, SerialMotors::new(config.estimator.wheels), 1_000 * MS);
    let l = config.limits;
    let g = config.estimator.wheels;
    let quantum_rate = 2.0 * g.rad_per_count(0).abs() / (0.5 / f64::from(MAX_SAMPLE_RATE_HZ));
    let x_dot_max = g.wheel_radius_m * (l.wheels.rate_rad_s + quantum_rate + l.gyro_rad_s) * (1.0 + 1e-9);
    let phi_max = std::f64::consts::PI
        + config.estimator.imu.pitch_offset_rad.abs()
        + l.gyro_rad_s * config.estimator.filter_time_constant_s
        + 1e-6;
    let mut seq = 0u8;
    let mut last_ping: Option<u64> = None;
    let mut bytes = wire(seq, &Message::Hello(hello));
    let mut bad = None;
    for (k, step) in steps.iter().enumerate() {
        let now = 1_000 * MS + k as u64 * MS;
        let t_us = 5_000_000u32.wrapping_add(k as u32 * 1000);
        let counts = 10 * k as i32;
        let mut imu = ImuSample {
            t_us,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
            fused_pitch_rad: f32::NAN,
        };
        let mut wheel = WheelSample {
            t_us,
            counts: [counts, -counts],
            counts_per_s: [10_000.0, -10_000.0],
        };
        let (field, v) = step.tamper;
        let f = f32::from_bits(v);
        match field {
            1 => imu.t_us = v,
            2..=4 => imu.gyro_rad_s[usize::from(field - 2)] = f,
            5..=7 => imu.accel_m_s2[usize::from(field - 5)] = f,
            8 => imu.fused_pitch_rad = f,
            9 => wheel.t_us = v,
            10 => wheel.counts[0] = v as i32,
            11 => wheel.counts[1] = v as i32,
            12 => wheel.counts_per_s[0] = f,
            13 => wheel.counts_per_s[1] = f,
            14 => imu.t_us = imu.t_us.wrapping_add(v % 4000),
            15 => wheel.counts[0] = wheel.counts[0].wrapping_add((v % 2000) as i32 - 1000),
            _ => {}
        }
        bytes.extend_from_slice(&step.noise);
        bytes.push(0);
        for m in [Message::Imu(imu), Message::Wheel(wheel)] {
            seq = seq.wrapping_add(1);
            bytes.extend(wire(seq, &m));
        }
        if let Some((echo, host_t0, rx, turnaround)) = step.pong {
            let host_t0 = if echo { last_ping.unwrap_or(host_t0) } else { host_t0 };
            seq = seq.wrapping_add(1);
            bytes.extend(wire(
                seq,
                &Message::Pong {
                    host_t0,
                    device_rx_us: rx,
                    device_tx_us: rx.wrapping_add(turnaround),
                },
            ));
        }
        if let Some((state, faults, a, b)) = step.status {
            seq = seq.wrapping_add(1);
            let status = Status {
                t_us,
                state,
                faults,
                rx_bad_frames: 0,
                applied_torque_nm: [f32::from_bits(a), f32::from_bits(b)],
            };
            bytes.extend(wire(seq, &Message::Status(status)));
        }
        link.receive(now, &bytes, |e| {
            if let LinkEvent::State(s) = e {
                let [phi, phi_dot, x, x_dot] = s.state;
                let ok = [phi, phi_dot, x, x_dot].iter().all(|v| v.is_finite())
                    && phi.abs() <= phi_max
                    && phi_dot.abs() <= l.gyro_rad_s
                    && x_dot.abs() <= x_dot_max;
                if !ok && bad.is_none() {
                    bad = Some(s.state);
                }
            }
        });
        bytes.clear();
        let mut out = Vec::new();
        link.poll(now, &Control::idle(true), |b| out.extend_from_slice(b));
        let mut d = FrameDecoder::new();
        d.push(&out, |x| {
            if let Decoded::Frame(Message::Ping { host_t0 }) = x {
                last_ping = Some(host_t0);
            }
        });
        prop_assert!(bad.is_none(), "an implausible state reached the rig: {:?}", bad);
    }
    // The estimator never had to reject anything itself: the plausibility layer did.
    prop_assert_eq!(link.rejected_samples(), 0);
    Ok(())
}

/// The emulated device's Hello (the configuration's defaults fit it).
fn good_hello() -> Hello {
    Emulator::new(EmulatorConfig::new(twip_plant::PlantConfig::paper()), 0).hello()
}

proptest! {
    #[test]
    fn a_link_fed_any_device_stream_emits_only_plausible_states(steps in steps()) {
        states_stay_plausible(good_hello(), &steps)?;
    }

    #[test]
    fn a_link_fed_any_hello_and_stream_emits_only_plausible_states(hello in arb_hello(), rates in (1u16..=MAX_SAMPLE_RATE_HZ, 1u16..=MAX_SAMPLE_RATE_HZ), steps in steps()) {
        // Half the time a Hello that fits but for its rates, so the samples are used.
        let hello = if hello.device_id % 2 == 0 {
            Hello { imu_rate_hz: rates.0, wheel_rate_hz: rates.1, ..good_hello() }
        } else {
            hello
        };
        states_stay_plausible(hello, &steps)?;
    }
}
