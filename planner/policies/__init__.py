"""Policies and what runs them: the `Policy` interface and one episode (`base`), the paper's
baselines and the solvers as policies (`baselines`), evaluation over episodes (`evaluate`), and
replaying an action file (`simulate`)."""
