"""IPOPT through CasADi: the options every solve of the package shares, and the return statuses.

IPOPT with the sparse linear solver MUMPS solves every problem of Section IV (eqs. 15 and 16), as in the
paper. :data:`STATUS_CODES` turns IPOPT's return status into the number the closed-loop log carries.
"""

from __future__ import annotations

#: Options of every solve: no output.
IPOPT_QUIET: dict = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
#: IPOPT return statuses accepted as a solution.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: Numeric codes of the statuses, logged as ``info["status_code"]``: IPOPT's ApplicationReturnStatus values,
#: and codes >= 100 for the MPC's own checks and the failures of the compiled solvers
#: (:mod:`tcu_lib.control.compiled`, :mod:`tcu_lib.control.linear_qp`).
STATUS_CODES = {
    "Solve_Succeeded": 0, "Solved_To_Acceptable_Level": 1, "Infeasible_Problem_Detected": 2,
    "Search_Direction_Becomes_Too_Small": 3, "Diverging_Iterates": 4, "User_Requested_Stop": 5,
    "Feasible_Point_Found": 6, "Maximum_Iterations_Exceeded": -1, "Restoration_Failed": -2,
    "Error_In_Step_Computation": -3, "Maximum_CpuTime_Exceeded": -4, "Maximum_WallTime_Exceeded": -5,
    "Not_Enough_Degrees_Of_Freedom": -10, "Invalid_Problem_Definition": -11, "Invalid_Option": -12,
    "Invalid_Number_Detected": -13, "Unrecoverable_Exception": -100, "NonIpopt_Exception_Thrown": -101,
    "Insufficient_Memory": -102, "Internal_Error": -199,
    "nonfinite_state": 101, "nonfinite_model_output": 102, "nonfinite_solution": 103, "exception": 104,
    "not_solved": 105, "qp_failed": 106, "ip_line_search_failed": 107, "ip_factorization_failed": 108,
    "ip_warm_start_stalled": 109,
    "unknown": 199,
}
