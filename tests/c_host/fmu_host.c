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
 *
 * usage: fmu_host --calls BINARY.so RESOURCE_URI GUID INSTANCE_NAME CALLS
 *   Runs the FMI calls listed in the file CALLS (one a line, tests/test_fmu_hardening.py) and
 *   prints one line "<call> -> <status>" per call (values after '=' for getters) on stdout; a
 *   failing call does not stop the list. Calls: instantiate [LOGGING], instantiate_nolog
 *   (callbacks without a logger), instantiate_me (fmi2ModelExchange), nullargs (NULL
 *   pointers where arrays or out-values belong), setup T0, enter, exit, step T H,
 *   setr VR X, getr VR, seti VR N, geti VR, sets VR TEXT (rest of the line), gets VR,
 *   getstate, setstate, freestate, statesize, serialize, deserialize,
 *   deserialize_file PATH (the bytes of a file, e.g. a crafted state: tests/test_state_fuzz.py),
 *   debuglog ON [CATEGORY...], terminate, reset, free. The logger treats the message as a printf format, as the FMI 2.0 standard
 *   says (a host that crashes on a '%' in a message shows the FMU passed it unescaped).
 *   Exit code 0 when the list ran to its end.
 *
 * The FMI 2.0 types come from fmus/fmi2_types.h (compile with -I fmus).
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

/* ---- --calls: a list of FMI calls, each status printed -------------------------------------- */
typedef fmi2Status (*IntIO)(fmi2Component, const fmi2ValueReference*, size_t, fmi2Integer*);
typedef fmi2Status (*StrIO)(fmi2Component, const fmi2ValueReference*, size_t, fmi2String*);
typedef fmi2Status (*StateIO)(fmi2Component, fmi2FMUstate*);
typedef fmi2Status (*StateSet)(fmi2Component, fmi2FMUstate);
typedef fmi2Status (*StateSize)(fmi2Component, fmi2FMUstate, size_t*);
typedef fmi2Status (*StateSer)(fmi2Component, fmi2FMUstate, fmi2Byte*, size_t);
typedef fmi2Status (*StateDeser)(fmi2Component, const fmi2Byte*, size_t, fmi2FMUstate*);
typedef fmi2Status (*DebugLog)(fmi2Component, fmi2Boolean, size_t, const fmi2String*);

static const char* STATUS[] = {"OK", "Warning", "Discard", "Error", "Fatal", "Pending"};

static const char* status_name(fmi2Status s) {
    return (s >= fmi2OK && s <= fmi2Pending) ? STATUS[s] : "?";
}

static int run_calls(void* lib, const char* uri, const char* guid, const char* name,
                     const char* calls) {
    FILE* in = fopen(calls, "r");
    if (!in) {
        fprintf(stderr, "cannot open %s\n", calls);
        return 2;
    }
    Instantiate instantiate = (Instantiate)sym(lib, "fmi2Instantiate");
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2CallbackFunctions cb_nolog = {NULL, calloc, free, NULL, NULL};
    fmi2Component c = NULL;
    fmi2FMUstate state = NULL;
    char line[8192];
    setvbuf(stdout, NULL, _IONBF, 0); /* a crash later keeps the lines printed so far */
    while (fgets(line, sizeof line, in)) {
        line[strcspn(line, "\r\n")] = '\0';
        char cmd[64] = "";
        unsigned vr = 0;
        double x = 0.0, y = 0.0;
        int n = 0, consumed = 0;
        if (sscanf(line, "%63s%n", cmd, &consumed) != 1) continue;
        const char* rest = line + consumed;
        fmi2Status st = fmi2OK;
        if (strncmp(cmd, "instantiate", 11) == 0) {
            int logging = 1;
            sscanf(rest, "%d", &logging);
            c = instantiate(name, strcmp(cmd, "instantiate_me") ? fmi2CoSimulation
                                                                : fmi2ModelExchange,
                            guid, uri, strcmp(cmd, "instantiate_nolog") ? &cb : &cb_nolog, 0,
                            logging);
            printf("%s -> %s\n", cmd, c ? "instance" : "NULL");
            continue;
        } else if (strcmp(cmd, "nullargs") == 0) {
            typedef fmi2Status (*RealStatus)(fmi2Component, fmi2StatusKind, fmi2Real*);
            typedef fmi2Status (*BoolStatus)(fmi2Component, fmi2StatusKind, fmi2Boolean*);
            fmi2String one_null[1] = {NULL};
            fmi2ValueReference vr0 = 0;
            fmi2Real x0 = 0.0;
            printf("getr NULL arrays -> %s\n",
                   status_name(((RealIO)sym(lib, "fmi2GetReal"))(c, NULL, 1, NULL)));
            printf("setr NULL arrays -> %s\n",
                   status_name(((RealIO)sym(lib, "fmi2SetReal"))(c, NULL, 1, NULL)));
            printf("sets NULL string -> %s\n", status_name(
                   ((StrIO)sym(lib, "fmi2SetString"))(c, &vr0, 1, one_null)));
            printf("realstatus NULL -> %s\n", status_name(((RealStatus)sym(
                   lib, "fmi2GetRealStatus"))(c, fmi2LastSuccessfulTime, NULL)));
            printf("booleanstatus NULL -> %s\n", status_name(((BoolStatus)sym(
                   lib, "fmi2GetBooleanStatus"))(c, fmi2Terminated, NULL)));
            printf("debuglog NULL categories -> %s\n", status_name(
                   ((DebugLog)sym(lib, "fmi2SetDebugLogging"))(c, 1, 2, NULL)));
            printf("step NULL instance -> %s\n",
                   status_name(((DoStep)sym(lib, "fmi2DoStep"))(NULL, 0.0, 0.01, 1)));
            printf("getr NULL instance -> %s\n",
                   status_name(((RealIO)sym(lib, "fmi2GetReal"))(NULL, &vr0, 1, &x0)));
            ((Free)sym(lib, "fmi2FreeInstance"))(NULL);
            printf("free NULL instance -> done\n");
            continue;
        } else if (strcmp(cmd, "setup") == 0) {
            sscanf(rest, "%lf", &x);
            st = ((Setup)sym(lib, "fmi2SetupExperiment"))(c, 0, 0.0, x, 0, 0.0);
        } else if (strcmp(cmd, "enter") == 0) {
            st = ((Simple)sym(lib, "fmi2EnterInitializationMode"))(c);
        } else if (strcmp(cmd, "exit") == 0) {
            st = ((Simple)sym(lib, "fmi2ExitInitializationMode"))(c);
        } else if (strcmp(cmd, "step") == 0) {
            sscanf(rest, "%lf %lf", &x, &y);
            st = ((DoStep)sym(lib, "fmi2DoStep"))(c, x, y, 1);
        } else if (strcmp(cmd, "setr") == 0) {
            sscanf(rest, "%u %lf", &vr, &x);
            st = ((RealIO)sym(lib, "fmi2SetReal"))(c, &vr, 1, &x);
        } else if (strcmp(cmd, "getr") == 0) {
            sscanf(rest, "%u", &vr);
            st = ((RealIO)sym(lib, "fmi2GetReal"))(c, &vr, 1, &x);
            printf("%s -> %s = %.17g\n", line, status_name(st), x);
            continue;
        } else if (strcmp(cmd, "seti") == 0) {
            sscanf(rest, "%u %d", &vr, &n);
            st = ((IntIO)sym(lib, "fmi2SetInteger"))(c, &vr, 1, &n);
        } else if (strcmp(cmd, "geti") == 0) {
            sscanf(rest, "%u", &vr);
            st = ((IntIO)sym(lib, "fmi2GetInteger"))(c, &vr, 1, &n);
            printf("%s -> %s = %d\n", line, status_name(st), n);
            continue;
        } else if (strcmp(cmd, "sets") == 0) {
            int used = 0;
            sscanf(rest, "%u %n", &vr, &used);
            fmi2String text = rest + used;
            st = ((StrIO)sym(lib, "fmi2SetString"))(c, &vr, 1, (fmi2String*)&text);
        } else if (strcmp(cmd, "gets") == 0) {
            fmi2String text = NULL;
            sscanf(rest, "%u", &vr);
            st = ((StrIO)sym(lib, "fmi2GetString"))(c, &vr, 1, &text);
            printf("%s -> %s = %s\n", line, status_name(st), text ? text : "(NULL)");
            continue;
        } else if (strcmp(cmd, "getstate") == 0) {
            st = ((StateIO)sym(lib, "fmi2GetFMUstate"))(c, &state);
        } else if (strcmp(cmd, "setstate") == 0) {
            st = ((StateSet)sym(lib, "fmi2SetFMUstate"))(c, state);
        } else if (strcmp(cmd, "freestate") == 0) {
            st = ((StateIO)sym(lib, "fmi2FreeFMUstate"))(c, &state);
        } else if (strcmp(cmd, "statesize") == 0) {
            size_t size = 0;
            st = ((StateSize)sym(lib, "fmi2SerializedFMUstateSize"))(c, state, &size);
        } else if (strcmp(cmd, "serialize") == 0) {
            fmi2Byte bytes[64];
            st = ((StateSer)sym(lib, "fmi2SerializeFMUstate"))(c, state, bytes, sizeof bytes);
        } else if (strcmp(cmd, "deserialize") == 0) {
            const fmi2Byte bytes[2] = {'{', '}'};
            st = ((StateDeser)sym(lib, "fmi2DeSerializeFMUstate"))(c, bytes, 2, &state);
        } else if (strcmp(cmd, "deserialize_file") == 0) { /* the bytes of file PATH */
            char path[4096] = "";
            sscanf(rest, " %4095[^\n]", path);
            FILE* fh = fopen(path, "rb");
            if (!fh) {
                fprintf(stderr, "cannot open %s\n", path);
                return 2;
            }
            fseek(fh, 0, SEEK_END);
            long size = ftell(fh);
            fseek(fh, 0, SEEK_SET);
            fmi2Byte* bytes = malloc(size > 0 ? (size_t)size : 1);
            size_t got = bytes ? fread(bytes, 1, (size_t)size, fh) : 0;
            fclose(fh);
            if (!bytes || got != (size_t)size) {
                fprintf(stderr, "cannot read %s\n", path);
                free(bytes);
                return 2;
            }
            st = ((StateDeser)sym(lib, "fmi2DeSerializeFMUstate"))(c, bytes, got, &state);
            free(bytes);
        } else if (strcmp(cmd, "debuglog") == 0) {
            char cats[8][128];
            fmi2String ptrs[8];
            int on = 1, used = 0, k = 0;
            sscanf(rest, "%d%n", &on, &used);
            rest += used;
            while (k < 8 && sscanf(rest, "%127s%n", cats[k], &used) == 1) {
                ptrs[k] = cats[k];
                rest += used;
                k++;
            }
            st = ((DebugLog)sym(lib, "fmi2SetDebugLogging"))(c, on, (size_t)k, ptrs);
        } else if (strcmp(cmd, "terminate") == 0) {
            st = ((Simple)sym(lib, "fmi2Terminate"))(c);
        } else if (strcmp(cmd, "reset") == 0) {
            st = ((Simple)sym(lib, "fmi2Reset"))(c);
        } else if (strcmp(cmd, "free") == 0) {
            ((Free)sym(lib, "fmi2FreeInstance"))(c);
            c = NULL;
            printf("free -> done\n");
            continue;
        } else {
            fprintf(stderr, "unknown call: %s\n", line);
            return 2;
        }
        printf("%s -> %s\n", line, status_name(st));
    }
    fclose(in);
    printf("end\n");
    return 0;
}

int main(int argc, char** argv) {
    if (argc == 7 && strcmp(argv[1], "--calls") == 0) {
        void* lib = dlopen(argv[2], RTLD_NOW | RTLD_LOCAL);
        if (!lib) {
            fprintf(stderr, "dlopen failed: %s\n", dlerror());
            return 3;
        }
        return run_calls(lib, argv[3], argv[4], argv[5], argv[6]);
    }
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
    {
        const char* home = getenv("PYTHONHOME"); /* the FMU must leave the environment alone */
        fprintf(stderr, "PYTHONHOME after fmi2Instantiate: %s\n", home ? home : "(unset)");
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
