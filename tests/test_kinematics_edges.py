"""Edge cases and exact values of robot/kinematics/pcc.py that its main tests left open:
each test here kills mutants that survived them (scripts/mutation.sh; docs/mutation.md)."""
