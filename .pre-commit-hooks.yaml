# pre-commit hooks of hybridcert (https://pre-commit.com). In a repository that keeps gain files:
#
#   repos:
#     - repo: <the hybridcert repository>
#       rev: <a tag or commit>
#       hooks:
#         - id: hybridcert-check
#           files: ^cars/.*/gains\.ya?ml$          # where your gain files live
#           args: [--params, cars/suv/params.yaml]  # optional: check against the car's current parameters
#
# The hook runs `hybridcert check` on every staged gain file (numpy only, a few seconds each) and fails the commit
# when a certificate record or a model/runtime consistency check does not hold (exit 1) or a file is not a valid
# gain file (exit 2). docs/ci.md has the CI jobs.
- id: hybridcert-check
  name: hybridcert check (gain files)
  description: Re-check every certificate of each changed gain file and its consistency with the car's parameters.
  entry: python -m hybridcert.precommit
  language: python
  files: (^|/)gains?[^/]*\.ya?ml$
  types: [yaml]
  pass_filenames: true
  require_serial: true
