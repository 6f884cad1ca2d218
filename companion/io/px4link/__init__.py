"""The PX4 link: one typed interface, :class:`~companion.io.px4link.protocol.Px4Link`
(:mod:`.protocol`, pure), and its MAVSDK implementation: :mod:`.mavsdk_link` (connection,
PX4's state, link delay, set-up), :mod:`.mavsdk_commands` (mode and arming commands),
:mod:`.mavsdk_ingest` (PX4's streams, checked where they enter), :mod:`.mavsdk_send`
(setpoints of each command path, mocap forwarding), :mod:`.clock` (PX4's boot clock).
Its second implementation goes through PX4's own Zenoh bridge (``[px4] link = "zenoh"``,
PX4 1.17+): :mod:`.zenoh_link`, :mod:`.zenoh_map` (pure), :mod:`.zenoh_ingest`,
:mod:`.zenoh_send`, :mod:`.zenoh_commands`, and :mod:`.mavsdk_params` for PX4's parameters
over MAVLink (its threading: Zenoh's callbacks only decode, check and hand over, as
MAVSDK's do; the watchdog's blocking Hold waits on a :class:`threading.Event`).

Which MAVSDK API, by measurement (``.venv/bin/python -m benchmarks.mavsdk_api``, 100 Hz
rate setpoints for 10 s to a pymavlink vehicle in another process, 2-core VM):

=================  ========  ===================  ===================  =================
variant            client    latency deadline ->  setpoint call on     loop lateness
                   CPU       arrival p50 / p99    the loop p50 / max   p99
=================  ========  ===================  ===================  =================
sync, on the loop  1.8 %     0.14 / 0.94 ms       26 us / 3.8 ms       2.2 ms
sync, own thread   2.4 %     0.22 / 1.11 ms       12 us / 0.06 ms      2.3 ms
asyncio API        3.6 %     0.23 / 1.25 ms       254 us / 5.4 ms      2.3 ms
=================  ========  ===================  ===================  =================

(The p99 and max figures are this VM's scheduling floor, docs/facts.md.) The asyncio API
(``mavsdk.asyncio``) sends each setpoint through ``loop.run_in_executor``: twice the CPU
and more latency for nothing, since ``set_attitude_rate`` never waits for the vehicle (it
encodes and sends one datagram; MAVSDK's own thread re-sends it every 50 ms). So the
service uses the **sync API**:

* setpoints and mocap forwarding (:mod:`.mavsdk_send`) are called directly on the loop:
  fire-and-forget sends, 26 us (actuator setpoints also through MavlinkDirect:
  :meth:`.mavsdk_send.SetpointSender.actuators`);
* everything that waits for an answer (arm, disarm, kill, mode changes, message rates) uses
  MAVSDK's ``*_async(callback)`` variants (:mod:`.mavsdk_commands`): nothing blocks, the
  callback resolves an asyncio future through ``loop.call_soon_threadsafe``, bounded by
  ``command_timeout_s``;
* subscriptions use sync callbacks (MAVSDK's thread) that only check, convert and hand
  over (:mod:`.mavsdk_ingest`); state changes (mode, armed, landed,
  connection) reach the loop with ``call_soon_threadsafe``. No callback ever calls MAVSDK
  (a blocking call there deadlocks MAVSDK's callback thread, docs/facts.md);
* the *blocking* calls exist only for the setpoint watchdog's own thread
  (:meth:`.mavsdk_commands.MavsdkCommands.hold_blocking`), which must work while the loop
  is stalled.
"""
