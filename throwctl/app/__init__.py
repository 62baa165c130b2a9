"""The verbs' own modules: each composes the layers below (session, executor, record, plan, perception) for one
verb family, and none is imported by them. `throwctl.cli` parses the command line and calls into these."""
