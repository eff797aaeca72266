/* ProcessPrng for wine 8, which has no bcryptprimitives.dll: Rust's standard library
 * (1.78 and later) imports it on Windows for its random seeds. tests/test_win64.py
 * builds this with MinGW-w64 and puts it beside armc.exe, so that armc.exe and the FMU
 * DLLs it loads start under wine; Windows 10 and later have their own. */
#include <windows.h>

#define RtlGenRandom SystemFunction036
BOOLEAN NTAPI RtlGenRandom(PVOID buffer, ULONG length);

BOOL WINAPI ProcessPrng(PBYTE data, SIZE_T length)
{
    while (length > 0) {
        ULONG n = length > 0x40000000 ? 0x40000000 : (ULONG)length;
        if (!RtlGenRandom(data, n))
            return FALSE;
        data += n;
        length -= n;
    }
    return TRUE;
}
