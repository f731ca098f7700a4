// Starts Swagger UI on the catalogue's /docs page. A file of its own, not an inline script, so that the
// page's Content-Security-Policy allows scripts from this server only ('self', no 'unsafe-inline').
(function () {
  "use strict";
  var root = document.getElementById("swagger-ui");
  SwaggerUIBundle({
    url: root.getAttribute("data-openapi-url"),
    dom_id: "#swagger-ui",
    layout: "BaseLayout",
    presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset],
    deepLinking: true,
    showExtensions: true,
    showCommonExtensions: true,
    // No badge from the online validator: the page asks nothing of any other server.
    validatorUrl: null,
  });
})();
