/*
 * FMI 2.0 status shim for the pythonfmu FMUs of this project (Linux).
 *
 * pythonfmu 0.7 cannot return fmi2Error from Python (a Python exception becomes fmi2Fatal and
 * crashes the host when the instance is freed). This shared library is the FMU's binary
 * (binaries/linux64/<modelIdentifier>.so): it loads pythonfmu's own binary, shipped next to it
 * as pythonfmu-export.so, forwards every FMI 2.0 function to it unchanged, and corrects two
 * statuses:
 *   - fmi2ExitInitializationMode: if the Python adapter rejected a parameter, its Integer
 *     variable `fmi_status` (value reference FMI_STATUS_VR, set at compile time) reads 3 and
 *     the call returns fmi2Error instead of fmi2OK (the message is already in the FMU log);
 *   - fmi2DoStep: the adapters return False only for errors (a non-finite input, a bad
 *     parameter, the model leaving its domain), which pythonfmu reports as fmi2Discard; the
 *     shim returns fmi2Error.
 * Everything else is passed through. Built by fmus/build.py with the system C compiler.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#ifndef FMI_STATUS_VR
#error "FMI_STATUS_VR must be defined"
#endif

#define EXPORT __attribute__((visibility("default")))

#include "fmi2_types.h"

static void* inner = NULL;

static void* load_inner(char* err, size_t n) {
    if (inner) return inner;
    Dl_info info;
    if (!dladdr((void*)&load_inner, &info) || !info.dli_fname) {
        snprintf(err, n, "status shim: cannot locate its own file");
        return NULL;
    }
    char path[4096];
    snprintf(path, sizeof path, "%s", info.dli_fname);
    char* slash = strrchr(path, '/');
    size_t dir = slash ? (size_t)(slash - path + 1) : 0;
    snprintf(path + dir, sizeof path - dir, "pythonfmu-export.so");
    inner = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!inner) snprintf(err, n, "status shim: cannot load %s: %s", path, dlerror());
    return inner;
}

/* the inner function, looked up once (GNU statement expression) */
/* When the host unloads this library (dlclose), unload pythonfmu's too: a host that loads the
 * FMU again from another folder must not accumulate copies (and their interpreter threads). */
__attribute__((destructor)) static void unload_inner(void) {
    if (inner) {
        dlclose(inner);
        inner = NULL;
    }
}

#define INNER(name) ({                                                    \
    static __typeof__(&name) fn_ = NULL;                                  \
    if (!fn_) fn_ = (__typeof__(&name))dlsym(inner, #name);               \
    fn_; })

/* ---- functions with a corrected status ---------------------------------------------------- */
EXPORT fmi2Status fmi2GetInteger(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]);

EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                     fmi2String resources, const fmi2CallbackFunctions* cb,
                                     fmi2Boolean visible, fmi2Boolean logging) {
    char err[4200] = "";
    if (!load_inner(err, sizeof err)) {
        if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Fatal, "", "%s", err);
        return NULL;
    }
    return INNER(fmi2Instantiate)(name, type, guid, resources, cb, visible, logging);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    fmi2Status s = INNER(fmi2ExitInitializationMode)(c);
    if (s <= fmi2Warning) {
        const fmi2ValueReference vr = FMI_STATUS_VR;
        fmi2Integer flag = 0;
        if (INNER(fmi2GetInteger)(c, &vr, 1, &flag) <= fmi2Warning && flag >= fmi2Error)
            return fmi2Error;
    }
    return s;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_set) {
    fmi2Status s = INNER(fmi2DoStep)(c, t, h, no_set);
    return s == fmi2Discard ? fmi2Error : s;
}

/* ---- plain forwarding ---------------------------------------------------------------------- */
EXPORT const char* fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char* fmi2GetVersion(void) { return "2.0"; }

#define FWD(ret, name, params, args) \
    EXPORT ret name params { return INNER(name) args; }

FWD(fmi2Status, fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n,
    const fmi2String cat[]), (c, on, n, cat))
EXPORT void fmi2FreeInstance(fmi2Component c) { INNER(fmi2FreeInstance)(c); }
FWD(fmi2Status, fmi2SetupExperiment, (fmi2Component c, fmi2Boolean td, fmi2Real tol,
    fmi2Real t0, fmi2Boolean sd, fmi2Real t1), (c, td, tol, t0, sd, t1))
FWD(fmi2Status, fmi2EnterInitializationMode, (fmi2Component c), (c))
FWD(fmi2Status, fmi2Terminate, (fmi2Component c), (c))
FWD(fmi2Status, fmi2Reset, (fmi2Component c), (c))
FWD(fmi2Status, fmi2GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    fmi2Real v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    fmi2Integer v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    fmi2Boolean v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    fmi2String v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Real v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2SetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Integer v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2SetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2Boolean v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
    const fmi2String v[]), (c, vr, n, v))
FWD(fmi2Status, fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate* s), (c, s))
FWD(fmi2Status, fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FWD(fmi2Status, fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate* s), (c, s))
FWD(fmi2Status, fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t* n),
    (c, s, n))
FWD(fmi2Status, fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[],
    size_t n), (c, s, b, n))
FWD(fmi2Status, fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t n,
    fmi2FMUstate* s), (c, b, n, s))
FWD(fmi2Status, fmi2GetDirectionalDerivative, (fmi2Component c,
    const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz,
    const fmi2Real dv[], fmi2Real dz[]), (c, u, nu, z, nz, dv, dz))
FWD(fmi2Status, fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2Integer o[], const fmi2Real v[]), (c, vr, n, o, v))
FWD(fmi2Status, fmi2GetRealOutputDerivatives, (fmi2Component c,
    const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]),
    (c, vr, n, o, v))
FWD(fmi2Status, fmi2CancelStep, (fmi2Component c), (c))
FWD(fmi2Status, fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status* v),
    (c, k, v))
FWD(fmi2Status, fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real* v),
    (c, k, v))
FWD(fmi2Status, fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k,
    fmi2Integer* v), (c, k, v))
FWD(fmi2Status, fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k,
    fmi2Boolean* v), (c, k, v))
FWD(fmi2Status, fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k,
    fmi2String* v), (c, k, v))
