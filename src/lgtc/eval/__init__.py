"""Evaluation: the one episode loop (``rollout``), trained networks as policies
(``policy``), animations (``animation``), figures (``plots``), the ``eval`` / ``render`` /
``expert`` / ``demo`` commands (``commands``) and the paper's experiments (``experiments``).
The pictures themselves are drawn next to the environment, in ``lgtc.env.render``."""
