"""The result file's format tag, shared by the writer and by the scenario loader (which
replans from a result file)."""

FORMAT = "kbplan-result"
#: 2 since kbplan 0.2.0: ``u`` carries ``hold`` and has N+1 rows under first-order hold
FORMAT_VERSION = 2
