"""The engine: one :class:`~groundstation.engine.station.Station` composing what it is given (a
:class:`~groundstation.mission.plan.FlightPlan`, a link factory, a clock) with the parts it owns: the fixed-rate
loop, the control tick (guidance, failsafes, response monitor), the mission runner, the snapshots and the flight
log. Its faces (headless ``fly``, the station process ``serve``, the lockstep simulator) build it; the TUI only
talks to the station process.

Modules: ``station`` (commands, lifecycle, the tick's shell: telemetry in, setpoints and actions out), ``tick``
(the pure :class:`ControlTick`: time, telemetry and formation state -> setpoints, failsafe actions, frame),
``commands`` (the :class:`Command` enum and its one ``availability`` rule), ``runner`` (mission steps, through the
small ``MissionHost`` protocol: it never imports the station), ``guidance`` (reference + pure core ->
setpoints), ``failsafe`` (pure decisions), ``link_delay`` (the in-flight link delay watch), ``loop``
(fixed-rate schedule + watchdog), ``snapshots`` / ``state`` (what is published), ``flightlog``,
``response_monitor``.

Threads and processes (who owns what):

- **The asyncio loop** (one thread) owns the engine: every ``Station`` attribute, the tick (synchronous, never
  awaits a vehicle), the mission runner task, the command coroutines, the link delay probes, the link's
  telemetry-storing tasks and the flight log. Only this thread reads or writes engine state; commands from clients arrive as coroutines on
  it (the server runs on the same loop).
- **The watchdog thread** (``loop.Watchdog``) only reads the loop's last tick time and, when ticks stop, calls
  ``Station._on_stall``: it records the stall (one tuple assignment, reported by the next tick), reads who is
  streaming and calls the link's ``halt_from_thread`` for them, which never needs the asyncio loop (the loop may
  be what is stuck).
- **The relay thread** (``link.relay``) owns the field sockets and forwards MAVLink between them and MAVSDK's
  private ports; it reports to the engine only through ``loop.call_soon_threadsafe`` (events).
- **MAVSDK's threads** (its native library, its callbacks, and the loop's default executor running blocking
  MAVSDK calls) hand telemetry to the loop through MAVSDK's asyncio streams, log lines through
  ``call_soon_threadsafe``; setpoints are handed to MAVSDK without waiting (``send_velocity_ned_nowait``).
- **The station process** (``groundstation serve``) runs this engine and its asyncio loop; the TUI is another
  process, attached over the local control socket: it never shares a GIL or a garbage collector with the tick.
  The emulator (``--sim``) is a child process that dies with its parent.
"""
