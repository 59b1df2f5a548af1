"""Closed-form and small iterative estimators, one geometric problem each: relative orientation
(coplanarity), resection, the DLT family."""
