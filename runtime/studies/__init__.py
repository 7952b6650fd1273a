"""Studies that measure the linearizations: model accuracy against the nonlinear plant
(``accuracy``, paper Sec. V) and numeric against symbolic Jacobians (``jacobians``).

Each study is a plain function returning its results; ``commands`` wraps them as CLI commands.
"""
