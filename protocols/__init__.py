"""Protocols: MAVLink 2 dialect + codec, Zenoh transport, link emulation, MCAP logging, key names.

May import `geol1` (shared core) only. Pure modules (no zenoh/mcap import): keys, link, bus
(codec and bus import pymavlink's generated dialect).

Public API (import the submodule you need; nothing heavy is imported here)
--------------------------------------------------------------------------
geol1.protocols.keys
    key(vehicle, process, msg_name) -> "geol1/<vehicle>/<process>/<MSG_NAME>"
    alive_key(vehicle, process) -> "geol1/<vehicle>/<process>/alive"
    any_process(vehicle, msg_name), vehicle_all(vehicle), ALL, ALL_ALIVE, parse(key), intersects(expr, key)
    PLANT, ONBOARD, GROUND, GCS, LOGGER; QoS; CONTROL, COMMAND, TELEMETRY, BULK; qos_for(key)

geol1.protocols.codec
    dialect                         the generated pymavlink module (mavlink_geol1.py from geol1.xml)
    Codec(system_id=1, component_id=1, *, key: SigningKey | None = None, validate=True)
        .message(name, **fields) -> msg       omitted fields are 0
        .pack(name, **fields) -> bytes        one MAVLink 2 frame (signed if name in SIGNED_MSGS and key)
        .encode(msg) -> bytes
        .decode(frame, stats: RxStats | None = None) -> msg | None   never raises; counts the reason
    RxStats  (delivered, dropped, malformed, bad_crc, unknown_id, unsigned, bad_signature, replayed,
              invalid; .rejected, .malformed_total, .as_dict())
    SigningKey(secret: bytes[32], link_id=0); SigningKey.from_file(path)   (repr hides the secret)
    SIGNED_MSGS, MSG_CLASSES, check_values(msg), to_fields(msg) -> dict, json_schema(name) -> dict
    field_specs(cls) -> [(name, type, array_len)]; signing_timestamp(t_unix=None)

geol1.protocols.bus   (the Bus interface; in-process implementation)
    Bus: .vehicle .process .clock; .key(msg_name); .publish(key, frame, t_pub=None)
         .subscribe(key_expr, *, latest=None, link=None, callback=None) -> Subscription
         .watch_alive(key_expr=ALL_ALIVE, on_change(key, alive)=None); .alive() -> set; .close()
    Subscription: .poll() -> Sample | None; .drain(); .recv(timeout, *, spin_s, nap_s, cycle=False)
         .stats: RxStats; .delays (DelayStats: p50, p99, max in s)
    Sample(key, frame, t_pub, t_rx)            times in s on the bus clock
    InProcNetwork(clock=SimClock()).bus(vehicle, process) -> InProcBus   deterministic, synchronous
    SimClock(t).set(t)/.advance(dt); WallClock()
    Node(bus, codec=None): .send(name, t_pub=None, **fields); .send_msg(msg)
         .subscribe(name, process="*", *, vehicle=None, latest=None, link=None) -> MsgSubscription
    MsgSubscription: .poll() -> msg | None; .recv(timeout); .drain(); .stats; .last (Sample);
         .link_stats(time_usec) -> GEOL1_LINK_STATS message
geol1.protocols.zenoh_bus
    ZenohBus(vehicle, process, config: zenoh.Config | None = None, *, clock=None, exclusive=False)
    zenoh_config(*, mode=None, listen=None, connect=None, file=None, multicast=False, lowlatency=False)
        (None: not given; peer mode, listen default_listen(connect), the file's values otherwise)
geol1.protocols.timesync   (pure)
    TimeSync(window=16, max_rtt=0.25, pending=8): .request(t) -> ts1 ns; .reply(tc1, ts1, t) -> bool;
        .to_local(t_remote) -> s | None; .offset, .rtt, .synced, .summary()
    add_arguments(parser) (--zenoh-config/--listen/--connect); config_from_args(args)
geol1.protocols.link   (pure)
    LinkProfile(...); PROFILES {"ideal", "wifi", "wifi-congested", "roaming"}; get_profile(name | "f.toml:NAME")
    profile_from_dict(d, where), load_profiles(path)
    LinkEmulator(profile, seed, direction): .send(item, t_send) -> bool; .pop_due(t_now); .next_due()
        .counters (sent, delivered, lost_ge, lost_outage, stalled, reordered); .delays (DelayStats)
    direction_seed(seed, "ground->onboard")  independent streams per direction
geol1.protocols.mcap_log
    McapLogger(path, *, flush_interval_s=0.5, chunk_size=256 KiB, compression="zstd", timer=True,
               poses=True, metadata=None)
        .record(key, frame, log_time_ns=None, publish_time_ns=None)   decode -> JSON channel per key
        .record_sample(sample); .attach(bus, key_expr="geol1/**"); .record_json(topic, title, d, t_ns)
        .log_pose(name, t_ns, x_ned, q_wxyz, vehicle="")  -> /tf + /pose/<vehicle>/<name> (foxglove)
        .flush(); .close()
    read_log(path, topics=None) -> Log: .topics {name: Topic}, .find(suffix), .indexed
        Topic: .t (log time s), .t_pub (s), ["field"] -> np.ndarray ((n,) or (n, k))
    iter_records(path); recover(src, dst) -> n; is_indexed(path); foxglove_schema("PoseInFrame")
geol1.protocols.gcs
    GcsBridge(target="udp:127.0.0.1:14550", *, key=None, on_arm(arm, force) -> (ok, text),
              armed() -> bool, heartbeat_hz=0.0, system_id=1, component_id=1)
        .attach(bus, vehicle=None) forwards FORWARD messages; without on_arm it is the bus process
            "gcs": GCS COMMAND_LONG -> geol1/<v>/gcs/COMMAND_LONG, bus COMMAND_ACK -> GCS (relay)
        .start() (thread) / .poll(); .close()
        .stats (RxStats), .commands [(command, param1, param2, result)]
geol1.protocols.rt
    try_realtime(priority=10) -> bool (SCHED_FIFO; call before zenoh.open so its threads inherit)
    pin_cpu(cpu | {cpus}) -> bool  (processes that hand frames back and forth: put them on one core)
geol1.protocols.router     `geol1 router [--zenoh-config FILE] [--listen EP]`
protocols/configs/*.json5  peer-loopback, router-vehicle (TLS + user/password), client-ground, client-vehicle
"""
