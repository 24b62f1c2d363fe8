/* Drives glassbox's controller against the simulator's plant through the C interface, as a car's
 * C stack would drive it against its own car: measure, step, send the command, prepare, move.
 *
 *   drive SETTINGS_JSON STEPS OUT.csv    the true state at every sample, one row per sample
 *   drive --bad-input SETTINGS_JSON      the boundary's refusals; exits 0 when every one holds
 */
#include "glassbox.h"
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int check(GbCode code, GbCode want, const char *what) {
    if (code != want) {
        fprintf(stderr, "%s: code %d, expected %d (%s)\n", what, (int)code, (int)want, gb_last_error());
        return 1;
    }
    printf("%s: code %d: %s\n", what, (int)code, gb_last_error());
    return 0;
}

static int drive(const char *settings, long steps, const char *path) {
    GbHandle c, p;
    if (gb_controller_new(settings, NULL, &c) != GB_CODE_OK) {
        fprintf(stderr, "controller: %s\n", gb_last_error());
        return 2;
    }
    if (gb_plant_new(settings, NULL, c, &p) != GB_CODE_OK) {
        fprintf(stderr, "plant: %s\n", gb_last_error());
        return 2;
    }
    FILE *out = fopen(path, "w");
    if (!out) {
        perror(path);
        return 2;
    }
    for (long k = 0; k < steps; k++) {
        GbMeasurement m;
        GbTold told;
        GbReport r;
        double t, x[6];
        if (gb_plant_measure(p, &m) || gb_plant_told(p, &told) || gb_plant_time(p, &t)) {
            fprintf(stderr, "plant: %s\n", gb_last_error());
            return 2;
        }
        if (m.fail_solve) gb_controller_inject_solver_failure(c);
        gb_controller_tell_regime(c, &told);
        GbCode code = gb_controller_step_with(c, t, m.controller, m.governor, 6, &r);
        if (code != GB_CODE_OK && code != GB_CODE_FALLBACK) {
            fprintf(stderr, "step %ld: %s\n", k, gb_last_error());
            return 2;
        }
        if (r.solved) gb_plant_actuate(p, r.u, r.latency_s);
        gb_controller_prepare(c);
        gb_plant_advance(p, x);
        fprintf(out, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", t, x[0], x[1], x[2], x[3], x[4],
                x[5], r.u[0], r.u[1]);
        int finite = 1;
        for (int i = 0; i < 6; i++) finite &= isfinite(x[i]) != 0;
        if (!finite) break;
    }
    fclose(out);
    if (gb_plant_free(p) || gb_controller_free(c)) return 2;
    return 0;
}

static int bad_input(const char *settings) {
    int bad = 0;
    GbHandle c = 0, p = 0;
    GbReport r;
    double y[6] = {0, 0, 0, 1, 0, 0};
    /* settings: malformed JSON, an unknown field, a bad value, a missing library, null */
    bad |= check(gb_controller_new("{", NULL, &c), GB_CODE_INVALID_SETTINGS, "malformed JSON");
    bad |= check(gb_controller_new("{\"horizon_typo\": 3}", NULL, &c), GB_CODE_INVALID_SETTINGS, "unknown field");
    bad |= check(gb_controller_new("{\"v_ref\": \"fast\"}", NULL, &c), GB_CODE_INVALID_SETTINGS, "bad value");
    bad |= check(gb_controller_new("{\"horizon\": 0}", NULL, &c), GB_CODE_INVALID_SETTINGS, "horizon 0");
    bad |= check(gb_controller_new("{\"library\": \"/nonexistent/library\"}", NULL, &c), GB_CODE_NOT_FOUND,
                 "missing library");
    bad |= check(gb_controller_new(NULL, NULL, &c), GB_CODE_NULL_POINTER, "null settings");
    bad |= check(gb_controller_new(settings, NULL, NULL), GB_CODE_NULL_POINTER, "null out");
    /* a good controller, then bad calls on it */
    bad |= check(gb_controller_new(settings, NULL, &c), GB_CODE_OK, "good settings");
    bad |= check(gb_controller_step(c, 0.0, y, 6, &r), GB_CODE_OK, "first step");
    gb_controller_prepare(c);
    double u_good[2] = {r.u[0], r.u[1]};
    double nan_y[6] = {0, 0, 0, NAN, 0, 0};
    bad |= check(gb_controller_step(c, 0.02, nan_y, 6, &r), GB_CODE_FALLBACK, "NaN measurement");
    if (!r.fallback || !isfinite(r.u[0]) || !isfinite(r.u[1])) {
        fprintf(stderr, "NaN measurement: the fallback command is not finite or not flagged\n");
        bad = 1;
    }
    printf("  last good command (%g, %g), fallback (%g, %g)\n", u_good[0], u_good[1], r.u[0], r.u[1]);
    gb_controller_prepare(c);
    double inf_y[6] = {INFINITY, 0, 0, 1, 0, 0};
    bad |= check(gb_controller_step(c, 0.04, inf_y, 6, &r), GB_CODE_FALLBACK, "inf measurement");
    gb_controller_prepare(c);
    bad |= check(gb_controller_step(c, 0.06, y, 5, &r), GB_CODE_INVALID_ARGUMENT, "5 values");
    bad |= check(gb_controller_step(c, 0.06, NULL, 6, &r), GB_CODE_NULL_POINTER, "null measurement");
    bad |= check(gb_controller_step(c, 0.06, y, 6, NULL), GB_CODE_NULL_POINTER, "null report");
    bad |= check(gb_controller_step(c, NAN, y, 6, &r), GB_CODE_INVALID_ARGUMENT, "NaN time");
    double w[1];
    size_t n = 0;
    bad |= check(gb_controller_weights(c, w, 1, &n), GB_CODE_INVALID_ARGUMENT, "weights buffer too small");
    bad |= check(gb_plant_new(settings, NULL, 987654321, &p), GB_CODE_INVALID_HANDLE, "plant of a bad controller");
    bad |= check(gb_controller_free(c), GB_CODE_OK, "free");
    bad |= check(gb_controller_step(c, 0.08, y, 6, &r), GB_CODE_INVALID_HANDLE, "step after free");
    bad |= check(gb_controller_prepare(c), GB_CODE_INVALID_HANDLE, "prepare after free");
    bad |= check(gb_controller_free(c), GB_CODE_INVALID_HANDLE, "double free");
    bad |= check(gb_controller_step(0, 0.0, y, 6, &r), GB_CODE_INVALID_HANDLE, "null handle");
    bad |= check(gb_plant_advance(0, NULL), GB_CODE_INVALID_HANDLE, "null plant handle");
    return bad;
}

int main(int argc, char **argv) {
    if (argc == 3 && strcmp(argv[1], "--bad-input") == 0) return bad_input(argv[2]);
    if (argc != 4) {
        fprintf(stderr, "usage: drive SETTINGS_JSON STEPS OUT.csv | drive --bad-input SETTINGS_JSON\n");
        return 2;
    }
    return drive(argv[1], atol(argv[2]), argv[3]);
}
