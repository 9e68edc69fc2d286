// The access token: where it comes from (`?token=` in the address, else this tab's session
// storage, else the remembered one in local storage), where it is kept, and the prompt that
// asks for one when the server refuses the page. DOM only inside the prompt's functions, so
// node imports the storage.

export const TOKEN_KEY = 'mmvi.token';

/**
 * The token of this page. `session` and `local` return the page's storages (a function,
 * because merely reading `sessionStorage` throws where storage is disabled); any of them
 * failing leaves the token for this page only.
 */
export class TokenStore {
  constructor({ query = null, session = () => null, local = () => null } = {}) {
    this.session = session;
    this.local = local;
    this.token = query || this.stored();
  }

  /** The kept token: this tab's first, then the remembered one; null without either. */
  stored() {
    try {
      return this.session()?.getItem(TOKEN_KEY) || this.local()?.getItem(TOKEN_KEY) || null;
    } catch {
      return null;
    }
  }

  /** Takes a token the user entered: kept for this tab, and on this device if `remember`. */
  set(token, remember) {
    this.token = token;
    try {
      this.session()?.setItem(TOKEN_KEY, token);
      if (remember) this.local()?.setItem(TOKEN_KEY, token);
      else this.local()?.removeItem(TOKEN_KEY);
    } catch {
      // storage unavailable (private mode): the token lives for this page only
    }
  }

  /** The request headers that carry it (none without a token). */
  headers() {
    return this.token ? { Authorization: `Bearer ${this.token}` } : {};
  }
}

/** What the prompt says: a token was refused, or the server needs one. */
export function tokenPromptText(token, reason) {
  return token
    ? `The server refused the token${reason ? `: ${reason}` : '.'} Enter another one.`
    : `This server needs an access token${reason ? ` (${reason})` : ''}.`;
}

/** Opens the token dialog (once: a dialog already open stays as it is). */
export function askToken(tokens, reason) {
  const dlg = document.getElementById('token-dialog');
  if (dlg.open) return;
  document.getElementById('token-reason').textContent = tokenPromptText(tokens.token, reason);
  document.getElementById('token-input').value = '';
  dlg.showModal();
}

/** A token entered in the dialog is kept and handed to `onToken(token)`. */
export function initTokenDialog(tokens, onToken) {
  const dlg = document.getElementById('token-dialog');
  dlg.addEventListener('close', () => {
    if (dlg.returnValue !== 'ok') return;
    const t = document.getElementById('token-input').value.trim();
    if (!t) return;
    tokens.set(t, document.getElementById('token-remember').checked);
    onToken(t);
  });
}
