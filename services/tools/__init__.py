"""Log tools: playback (replay), lockstep re-run of one service against a log (replay_check), and
offline plots and summary tables of a log (analyze). They read logs with services.tools.lcmlog,
which reports a truncated or corrupt log with the byte offset of the bad event."""
