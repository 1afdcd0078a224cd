"""The Visual-RRT paper's reported numbers, for reports to show BESIDE ours.

Copied by hand from the tables of ``paper/visual-rrt.tex`` (the paper's
LaTeX source; table labels given per block). These are the paper's results
(an RTX 4090, its own renderer and dataset), never ours: ``report`` prints
them in separate, labelled columns. Bins are 0.5, 1.0, 1.5, 2.0, 2.5 rad;
the last value of each row is the paper's "Avg." column.
"""

from __future__ import annotations

BINS = ("0.5", "1.0", "1.5", "2.0", "2.5")
ROBOT_LABELS = {"panda": "Franka", "ur5e": "UR5e", "ur5e_robotiq": "UR5e + 2F-85", "fetch": "Fetch"}

# Tab. 1 (\label{tab:mp}): visual-goal motion planning. {robot: {method: {metric: [5 bins + avg]}}}
TABLE1 = {
    "panda": {
        "dr_robot": {"sr": [59.8, 21.5, 9.5, 4.2, 1.5, 19.3], "time_s": [9.08, 9.67, 9.57, 12.41, 10.52, 10.25],
                     "pl": [2.75, 3.59, 4.26, 5.32, 6.06, 4.40]},
        "prof_robot": {"sr": [71.2, 27.3, 12.2, 5.3, 2.0, 23.6], "time_s": [12.24, 13.14, 13.22, 15.48, 13.98, 13.61],
                       "pl": [1.18, 1.77, 2.33, 3.10, 3.78, 2.43]},
        "dr_robot_rrt_star": {"sr": [71.5, 28.3, 12.2, 5.2, 2.0, 23.8],
                              "time_s": [19.13, 19.67, 19.07, 21.22, 19.31, 19.68],
                              "pl": [0.50, 0.99, 1.40, 1.90, 2.49, 1.46]},
        "vrrt": {"sr": [93.0, 89.0, 81.7, 67.7, 44.7, 75.2], "time_s": [17.44, 19.16, 21.46, 23.82, 26.32, 21.64],
                 "pl": [0.50, 1.03, 1.62, 2.18, 2.70, 1.61]},
    },
    "ur5e": {
        "dr_robot": {"sr": [67.0, 37.9, 18.7, 5.0, 1.0, 25.9], "time_s": [3.56, 3.45, 3.61, 3.94, 2.32, 3.38],
                     "pl": [1.54, 2.47, 2.93, 3.51, 3.58, 2.80]},
        "prof_robot": {"sr": [71.0, 40.2, 19.6, 5.3, 4.0, 28.0], "time_s": [6.27, 6.13, 6.24, 6.56, 5.67, 6.17],
                       "pl": [0.71, 1.28, 1.83, 2.28, 3.01, 1.82]},
        "dr_robot_rrt_star": {"sr": [70.7, 40.5, 19.7, 5.5, 4.0, 28.1],
                              "time_s": [13.52, 13.51, 13.70, 14.06, 12.44, 13.45],
                              "pl": [0.50, 1.02, 1.52, 2.00, 2.55, 1.52]},
        "vrrt": {"sr": [87.3, 87.5, 85.2, 76.2, 62.7, 79.8], "time_s": [11.08, 12.26, 12.76, 15.43, 17.42, 13.79],
                 "pl": [0.50, 1.02, 1.58, 2.14, 2.65, 1.58]},
    },
    "fetch": {
        "dr_robot": {"sr": [56.7, 22.7, 8.7, 4.3, 1.0, 18.7], "time_s": [4.49, 5.65, 6.45, 5.94, 6.46, 5.80],
                     "pl": [1.47, 2.19, 2.89, 2.76, 3.43, 2.55]},
        "prof_robot": {"sr": [63.2, 28.2, 12.0, 5.2, 1.0, 21.9], "time_s": [7.48, 8.72, 9.19, 10.43, 9.32, 9.03],
                       "pl": [0.92, 1.47, 2.13, 2.69, 2.87, 2.02]},
        "dr_robot_rrt_star": {"sr": [64.5, 29.2, 12.3, 5.2, 1.0, 22.4],
                              "time_s": [18.81, 20.33, 20.98, 20.17, 21.67, 20.39],
                              "pl": [0.47, 0.98, 1.49, 1.93, 2.46, 1.47]},
        "vrrt": {"sr": [90.2, 85.7, 81.7, 64.2, 45.3, 73.4], "time_s": [21.47, 24.49, 28.01, 29.53, 33.56, 27.41],
                 "pl": [0.53, 1.12, 1.68, 2.22, 2.82, 1.68]},
    },
}

# Tab. 2 (\label{tab:recon}): pose reconstruction (no obstacles). Error = mean joint error (rad).
TABLE2 = {
    "panda": {
        "dr_robot": {"sr": [92.0, 53.0, 21.0, 11.0, 2.0, 35.8], "error": [0.048, 0.315, 0.603, 0.878, 1.097, 0.588],
                     "psnr": [30.19, 26.83, 23.44, 22.34, 21.29, 24.82]},
        "vrrt": {"sr": [100.0, 99.0, 84.0, 70.0, 41.0, 78.8], "error": [0.015, 0.019, 0.098, 0.159, 0.420, 0.142],
                 "psnr": [30.84, 30.92, 30.10, 29.39, 27.82, 29.81]},
    },
    "ur5e": {
        "dr_robot": {"sr": [80.0, 57.0, 32.0, 19.0, 7.0, 39.0], "error": [0.146, 0.316, 0.568, 0.762, 1.073, 0.573],
                     "psnr": [32.95, 30.13, 28.04, 26.50, 24.74, 28.47]},
        "vrrt": {"sr": [100.0, 98.0, 92.0, 74.0, 55.0, 83.8], "error": [0.016, 0.023, 0.037, 0.129, 0.297, 0.101],
                 "psnr": [34.69, 34.73, 34.48, 34.08, 33.44, 34.28]},
    },
    "fetch": {
        "dr_robot": {"sr": [84.0, 42.0, 23.0, 20.0, 7.0, 35.2], "error": [0.085, 0.484, 0.703, 0.772, 1.032, 0.615],
                     "psnr": [28.49, 24.59, 22.99, 22.97, 21.92, 24.19]},
        "vrrt": {"sr": [100.0, 91.0, 76.0, 59.0, 35.0, 72.2], "error": [0.011, 0.086, 0.205, 0.344, 0.615, 0.252],
                 "psnr": [29.87, 29.43, 28.78, 28.54, 27.99, 28.92]},
    },
}

# Tab. 5 (\label{tab:analysis_noisy_q}): UR5e motion planning SR with a noisy goal hint.
TABLE5 = {
    "vrrt_hint0.05": [90.7, 92.8, 91.0, 93.0, 93.8, 92.3],
    "vrrt_hint0.10": [89.2, 91.0, 91.2, 91.3, 90.2, 90.6],
    "vrrt_hint0.15": [86.8, 90.0, 91.0, 89.7, 90.0, 89.5],
    "vrrt_hint0.20": [87.8, 89.5, 90.5, 88.3, 89.0, 89.0],
}

# Tab. 4 (\label{tab:adam}): UR5e SR for Adam's beta1, beta2.
TABLE_BETA = {
    "vrrt_b1_0.5_b2_0.9": [38.7, 29.4, 26.9, 25.7, 27.5, 29.6],
    "vrrt_b1_0.7_b2_0.9": [76.5, 68.0, 66.3, 59.0, 49.0, 63.8],
    "vrrt": [87.3, 87.5, 85.2, 76.2, 62.7, 79.8],
    "vrrt_b1_0.99_b2_0.9": [78.0, 70.7, 67.6, 61.7, 47.8, 65.2],
    "vrrt_b1_0.9_b2_0.99": [87.0, 88.3, 83.7, 77.5, 58.0, 78.9],
    "vrrt_b1_0.9_b2_0.999": [86.8, 88.3, 85.6, 73.8, 61.0, 79.1],
}

# Tab. S1 (\label{tab:suppl_geom_distribution}): UR5e SR by frontier strategy.
TABLE_S1 = {
    "vrrt": [87.3, 87.5, 85.2, 76.2, 62.7, 79.8],
    "vrrt_kappa0.7": [86.7, 88.3, 83.4, 74.0, 55.0, 77.5],
    "vrrt_kappa0.5": [86.3, 85.7, 82.6, 72.5, 54.2, 76.2],
    "vrrt_uniform": [17.3, 3.5, 1.3, 0.3, 0.8, 4.7],
    "vrrt_topk": [86.8, 86.7, 82.7, 71.3, 53.2, 76.1],
}

# Tab. S2 (\label{tab:suppl_optim}): UR5e SR by inherited optimizer state.
TABLE_S2 = {
    "vrrt_sgd": [21.8, 3.8, 2.2, 4.7, 3.5, 7.2],
    "vrrt_momentum0.5": [37.8, 16.3, 10.1, 12.8, 10.8, 17.6],
    "vrrt_momentum0.7": [54.0, 28.6, 21.3, 22.2, 16.7, 28.5],
    "vrrt_momentum0.8": [68.8, 38.6, 32.9, 26.7, 15.3, 36.5],
    "vrrt_momentum0.85": [73.2, 49.4, 38.7, 31.5, 22.0, 43.0],
    "vrrt_momentum0.9": [73.8, 60.4, 46.3, 37.7, 23.5, 48.3],
    "vrrt_momentum0.95": [72.3, 67.5, 57.1, 43.7, 32.2, 54.6],
    "vrrt_adagrad": [83.3, 80.4, 71.9, 59.2, 43.5, 67.7],
    "vrrt_rmsprop": [89.5, 80.2, 70.6, 53.8, 42.7, 67.4],
    "vrrt_lion": [87.8, 86.3, 81.6, 64.3, 47.3, 73.5],
    "vrrt": [87.3, 87.5, 85.2, 76.2, 62.7, 79.8],
}

# Tab. S3 (\label{tab:suppl_mp_pathlength}): RRT* path length (rad) to each method's recovered goals.
TABLE_S3 = {
    "panda": {"dr_robot_rrt_star": [0.50, 0.99, 1.40, 1.90, 2.49, 1.46],
              "rrt_star_to_vrrt": [0.50, 1.00, 1.55, 2.08, 2.63, 1.55]},
    "ur5e": {"dr_robot_rrt_star": [0.50, 1.02, 1.52, 2.00, 2.55, 1.52],
             "rrt_star_to_vrrt": [0.50, 1.01, 1.55, 2.10, 2.59, 1.55]},
    "fetch": {"dr_robot_rrt_star": [0.47, 0.98, 1.49, 1.93, 2.46, 1.47],
              "rrt_star_to_vrrt": [0.49, 1.00, 1.52, 2.07, 2.57, 1.53]},
}

# Fig. 6 (\label{fig:ablation_expl}) gives the r and eta ablations as plots only; the paper states
# the default (r = 0.3, eta = 0.7) row, which is Tab. 1's UR5e vRRT SR.
DEFAULT_UR5E_SR = TABLE1["ur5e"]["vrrt"]["sr"]
