"""Study logic on the service's database, one module per concern; the routes are thin wrappers.

* ``studies``: a study's design (create, find, describe);
* ``pairs``: which succeeded jobs a comparison pairs;
* ``participation``: enrolment, group drawing, trials and choices;
* ``results``: Table 1, participants' quality, the CSV exports;
* ``assets``: the meshes a participant's browser fetches.

Every function takes a SQLAlchemy ``Session``; errors are ``server.core.errors`` classes.
"""
