/*
 * A minimal FMI 2.0 co-simulation host in C, used by tests/test_thirdparty.py to drive the
 * controller FMU outside Python: dlopen the FMU binary, fmi2Instantiate,
 * fmi2SetupExperiment, fmi2Enter/ExitInitializationMode, then for each recorded row
 * fmi2SetReal (inputs) + fmi2DoStep + fmi2GetReal (outputs); fmi2Terminate,
 * fmi2FreeInstance.
 *
 * usage: fmu_host BINARY.so RESOURCE_URI GUID INSTANCE_NAME SCRIPT OUTPUT
 *   SCRIPT: line 1 "n_in n_out h t0 n_rows", line 2 the n_in input value references,
 *           line 3 the n_out output value references, then n_rows lines of n_in input values;
 *           row 0 holds the inputs at t0 (set before fmi2ExitInitializationMode), row k+1
 *           the inputs set before the step from t0 + k h.
 *   OUTPUT: n_rows lines of the n_out outputs read after initialization and after each step.
 * exit codes: 0 ok, 2 usage/IO, 3 dlopen failed, 4 missing symbol, 5 an FMI call failed.
 * The FMI 2.0 types come from fmus/fmi2_types.h (compile with -I fmus).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

#include "fmi2_types.h" /* from fmus/ */

typedef fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                     const fmi2CallbackFunctions*, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*Setup)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean,
                            fmi2Real);
typedef fmi2Status (*Simple)(fmi2Component);
typedef fmi2Status (*RealIO)(fmi2Component, const fmi2ValueReference*, size_t, fmi2Real*);
typedef fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef void (*Free)(fmi2Component);

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list args;
    (void)env;
    fprintf(stderr, "[%d] %s (%s): ", (int)status, name, category ? category : "");
    va_start(args, message);
    vfprintf(stderr, message, args);
    va_end(args);
    fputc('\n', stderr);
}

static void* sym(void* lib, const char* name) {
    void* f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s: %s\n", name, dlerror());
        exit(4);
    }
    return f;
}

#define CHECK(call, what)                                                   \
    do {                                                                    \
        fmi2Status s_ = (call);                                             \
        if (s_ > fmi2Warning) {                                             \
            fprintf(stderr, "%s failed with status %d\n", what, (int)s_);   \
            exit(5);                                                        \
        }                                                                   \
    } while (0)

int main(int argc, char** argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: %s BINARY RESOURCE_URI GUID NAME SCRIPT OUTPUT\n", argv[0]);
        return 2;
    }
    void* lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "dlopen failed: %s\n", dlerror());
        return 3;
    }
    Instantiate instantiate = (Instantiate)sym(lib, "fmi2Instantiate");
    Setup setup = (Setup)sym(lib, "fmi2SetupExperiment");
    Simple enter = (Simple)sym(lib, "fmi2EnterInitializationMode");
    Simple exit_init = (Simple)sym(lib, "fmi2ExitInitializationMode");
    Simple terminate = (Simple)sym(lib, "fmi2Terminate");
    RealIO set_real = (RealIO)sym(lib, "fmi2SetReal");
    RealIO get_real = (RealIO)sym(lib, "fmi2GetReal");
    DoStep do_step = (DoStep)sym(lib, "fmi2DoStep");
    Free free_instance = (Free)sym(lib, "fmi2FreeInstance");

    FILE* in = fopen(argv[5], "r");
    FILE* out = fopen(argv[6], "w");
    if (!in || !out) {
        fprintf(stderr, "cannot open %s or %s\n", argv[5], argv[6]);
        return 2;
    }
    int n_in, n_out, n_rows;
    double h, t0;
    if (fscanf(in, "%d %d %lf %lf %d", &n_in, &n_out, &h, &t0, &n_rows) != 5) return 2;
    fmi2ValueReference* vin = malloc(sizeof(*vin) * n_in);
    fmi2ValueReference* vout = malloc(sizeof(*vout) * n_out);
    double* u = malloc(sizeof(double) * n_in);
    double* y = malloc(sizeof(double) * n_out);
    for (int i = 0; i < n_in; i++) if (fscanf(in, "%u", &vin[i]) != 1) return 2;
    for (int i = 0; i < n_out; i++) if (fscanf(in, "%u", &vout[i]) != 1) return 2;

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate(argv[4], fmi2CoSimulation, argv[3], argv[2], &cb, 0, 1);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 5;
    }
    CHECK(setup(c, 0, 0.0, t0, 0, 0.0), "fmi2SetupExperiment");
    CHECK(enter(c), "fmi2EnterInitializationMode");
    for (int k = 0; k < n_rows; k++) {
        for (int i = 0; i < n_in; i++) if (fscanf(in, "%lf", &u[i]) != 1) return 2;
        CHECK(set_real(c, vin, n_in, u), "fmi2SetReal");
        if (k == 0) {
            CHECK(exit_init(c), "fmi2ExitInitializationMode");
        } else {
            CHECK(do_step(c, t0 + (k - 1) * h, h, 1), "fmi2DoStep");
        }
        CHECK(get_real(c, vout, n_out, y), "fmi2GetReal");
        for (int i = 0; i < n_out; i++) fprintf(out, i ? " %.17g" : "%.17g", y[i]);
        fputc('\n', out);
    }
    CHECK(terminate(c), "fmi2Terminate");
    free_instance(c);
    fclose(out);
    fclose(in);
    return 0;
}
