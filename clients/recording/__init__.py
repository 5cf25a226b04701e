"""Foxglove recordings and live view of Lodestar runs: MCAP files, the live WebSocket server, replay.

- `channels`: the one mapping from Lodestar's messages and Zenoh keys to Foxglove channels and
  schemas (topics ``/lodestar/pose/{robot}``, ...; see its docstring for the table);
- `sink.Recorder`: logs those channels to an MCAP file and/or Foxglove's WebSocket server;
- `simulated.record_result`: a simulated run from the simulator's log, in simulated time;
- `live.ZenohRecorder`: a live run from the Zenoh topics, in wall-clock time;
- `reader`: reads a recording back, rebuilds the run, summarises it (``lodestar replay``).
"""

from clients.recording.channels import CHANNELS, FRAME, SCHEMAS, ChannelSpec
from clients.recording.reader import Recording, RecordingFormatError, read_recording, summarize
from clients.recording.simulated import record_result
from clients.recording.sink import Recorder, RecordingError

__all__ = ["CHANNELS", "FRAME", "SCHEMAS", "ChannelSpec", "Recorder", "Recording", "RecordingError",
           "RecordingFormatError", "read_recording", "record_result", "summarize"]
