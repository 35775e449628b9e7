"""Failure campaigns: many scenarios from one spec, run in parallel, into one database.

``ftc-ros campaign run SPEC.yaml --out DIR`` (:mod:`.run`), the spec format
(:mod:`.spec`), a case in a worker (:mod:`.worker`), where cases run (:mod:`.pool`),
the database (:mod:`.db`) and ``ftc-ros campaign report DIR`` (:mod:`.report`).
See ``docs/campaigns.md``.
"""
