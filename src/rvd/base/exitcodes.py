"""Exit codes of every rvd command and node (one table; docs/interfaces.md lists them).

Scripts can rely on them: ``demo.sh && next`` goes on only after a clean run.
"""
import signal

OK = 0              # the run ended normally, or the command did what it was asked
FAILURE = 1         # something failed (a node crashed, a file could not be written, a check failed)
USAGE = 2           # invalid command line, configuration or parameter (the message names it)
NO_CONTROLLER = 3   # the plant saw no wrench within startup_timeout_s
DIVERGED = 4        # the plant state diverged (non-finite or beyond scenario.divergence): the run ended there
INTRUDED = 5        # a publisher outside the run's description was seen on a loop topic
ALTERED = 6         # the run completed, but its controller was reset, deactivated or handed over during it
CANNOT_TELL = 7     # a check that could not decide (rvd-replay: no step flown by the re-run law, or unknown provenance)
INTERRUPTED = 130   # stopped by Ctrl-C / SIGINT or SIGTERM (128 + SIGINT, the shell's convention)

NAMES = {OK: "ok", FAILURE: "failure", USAGE: "usage", NO_CONTROLLER: "no controller", DIVERGED: "diverged",
         INTRUDED: "intruded", ALTERED: "altered", CANNOT_TELL: "cannot tell",
         INTERRUPTED: "interrupted"}
MEANINGS = {
    OK: "the run ended normally, or the command did what it was asked",
    FAILURE: "something failed (a node crashed, a file could not be written, the bag is not finalized, a check "
             "failed)",
    USAGE: "invalid command line, configuration or parameter (the message names it)",
    NO_CONTROLLER: "no controller: no wrench within `startup_timeout_s`",
    DIVERGED: "the plant's state diverged (non-finite or beyond `scenario.divergence`): the run ended there",
    INTRUDED: "a publisher outside the run's description was seen on a loop topic, a node outside it held a "
              "client of one of its state-changing services, or two sources answered one step",
    ALTERED: "the run completed, but not as described: its steps were flown by more than one controller, or a "
             "controller or the estimator took a state-changing call while it ran (the summary names each)",
    CANNOT_TELL: "a check could not decide: `rvd-replay --rerun-controller` found no step flown by the controller "
                 "it re-ran, or steps whose commander is unknown or disputed (D80)",
    INTERRUPTED: "stopped by Ctrl-C / SIGINT or SIGTERM (128 + SIGINT)",
}

#: A node whose middleware teardown hangs after its work is done (a DDS entity's destruction stuck in C
#: with the GIL held, which no Python watchdog can interrupt) is ended by the kernel's alarm it set
#: (rvd_ros.runtime, D87): it exits by this signal, code -TEARDOWN_SIGNAL, which the launcher names.
TEARDOWN_SIGNAL = signal.SIGALRM

