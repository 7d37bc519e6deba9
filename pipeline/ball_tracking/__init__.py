"""SPINSIGHT-style ball tracking logs to evaluation cases.

Not built yet: issue #5. Its contracts are ``data_schemas.ball_events`` (the parsed
log) and ``data_schemas.eval_cases`` (the fitted incoming balls).
"""
