"""Questions asked of many runs: `hil compare` (with the float oracle and the classical
front), `hil sweep`, `hil tune`, the attacks on the authenticated commands, frame fuzzing
and processor-in-the-loop."""
