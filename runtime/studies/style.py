"""How every figure and table names and draws a method: one colour, line style and label each."""

# matplotlib colours, the same in every figure (accuracy, steps, robustness, bench)
METHOD_COLORS = {"ts": "tab:blue", "fs": "tab:orange", "ct": "tab:green"}
# line styles on top of the colours, so the curves stay apart in grey print
METHOD_LINESTYLES = {"ts": "-", "fs": "--", "ct": "-."}
# the linearization's name (accuracy) and the controller's (closed loop)
METHOD_NAMES = {"ts": "TS", "fs": "FS", "ct": "CT"}
METHOD_LABELS = {method: f"{name}-MPC" for method, name in METHOD_NAMES.items()}
