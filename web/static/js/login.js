"use strict";
document.getElementById("login-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.currentTarget;
  const error = document.getElementById("login-error");
  error.hidden = true;
  try {
    await polishcell.api("POST", "/api/v1/auth/login", {
      username: form.username.value,
      password: form.password.value,
    });
    location.assign(form.dataset.next || "/");
  } catch (err) {
    error.textContent = polishcell.explain(err);
    error.hidden = false;
  }
});
